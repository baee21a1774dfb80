"""The ``octosplat`` command line: plugins, config, doctor, and the commands plugins add.

User errors (bad config, unknown plugin, bad input) print one clear message per problem and
exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

import yaml

from octosplat import __version__
from octosplat.core.errors import OctoSplatError

log = logging.getLogger("octosplat")


def _console():
    from rich.console import Console

    return Console(stderr=False, highlight=False)


def cmd_plugins(args: argparse.Namespace) -> int:
    """List plugin distributions, versions and what each registered (by name, nothing imported).

    With ``--check``, also import and check every registered component; exit status 1 when a
    plugin or a component failed.
    """
    from octosplat.plugins import get_registry

    registry = get_registry()
    ok = registry.check() if args.check else True
    infos = [p.as_dict() for p in registry.plugins.values()]
    if args.json:
        print(json.dumps({"plugins": infos}, indent=2))
        return 0 if ok else 1
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"octosplat {__version__}: plugins")
    for col in ("plugin", "distribution", "version", "registered"):
        table.add_column(col)
    for p in infos:
        reg = "; ".join(f"{k}: {', '.join(v)}" for k, v in p["registered"].items()) or "-"
        if p["error"]:
            reg = f"[red]not loaded: {escape(p['error'])}[/red]"
        for key, why in p["component_errors"].items():
            reg += f"\n[red]{escape(key)} failed: {escape(why)}[/red]"
        table.add_row(p["name"], p["distribution"], p["version"], reg)
    _console().print(table)
    return 0 if ok else 1


def cmd_config_show(args: argparse.Namespace) -> int:
    """Print the resolved pipeline config as YAML."""
    from octosplat.config import dump_config, load_config

    cfg = load_config(args.config, args.set)
    sys.stdout.write(yaml.safe_dump(dump_config(cfg), sort_keys=False))
    return 0


def cmd_config_validate(args: argparse.Namespace) -> int:
    """Validate configs; report every problem."""
    from octosplat.config import load_config

    status = 0
    for path in args.config:
        try:
            load_config(path, args.set)
            print(f"{path}: ok")
        except OctoSplatError as e:
            n = len(getattr(e, "messages", [None]))
            print(f"{path}: invalid ({n} problem{'s' if n != 1 else ''})", file=sys.stderr)
            print(str(e), file=sys.stderr)
            status = 2
    return status


def cmd_config_schema(args: argparse.Namespace) -> int:
    """Print the JSON Schema of the pipeline config (for editors' YAML validation)."""
    from octosplat.config.schema import pipeline_schema

    text = json.dumps(pipeline_schema(), indent=2)
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(text + "\n", encoding="utf-8")
    else:
        print(text)
    return 0


def cmd_doctor(args: argparse.Namespace) -> int:
    """Report the environment and build the compiled kernels ahead of time."""
    import platform

    import torch

    print(f"octosplat {__version__}, Python {platform.python_version()}, {platform.machine()}")
    print(f"torch {torch.__version__}, CUDA available: {torch.cuda.is_available()}")
    status = 0
    if args.build:
        from octosplat.core import native

        for name, builder in native.registered_kernels().items():
            try:
                builder()
                print(f"kernel {name}: built ({native.cache_root()})")
            except Exception as e:  # report every kernel, then fail
                print(f"kernel {name}: FAILED: {e}", file=sys.stderr)
                status = 1
    return status


def cmd_run(args: argparse.Namespace) -> int:
    """Run the active-mapping mission (or resume one) and write the run folder."""
    from octosplat.config import load_config
    from octosplat.pipeline.run import run

    if args.resume:
        if args.config:
            print("error: give either CONFIG or --resume DIR, not both", file=sys.stderr)
            return 2
        run_args = {"out_dir": args.resume, "resume": True}
        out = args.resume
    else:
        if not args.config:
            print("error: CONFIG is required (or --resume DIR)", file=sys.stderr)
            return 2
        cfg = load_config(args.config, args.set)
        out = args.out or cfg.output.dir
        run_args = {"config": cfg, "out_dir": out}
    run_args.update(record=args.record, progress=args.progress)
    if not args.view:
        _print_metrics(run(**run_args), out)
        return 0
    from octosplat.view.commands import run_with_viewer, serve, start_viewer

    viewer = start_viewer(args.view_host, args.view_port)  # before the run: no viser, no run
    _print_metrics(run_with_viewer(viewer, run, **run_args), out)
    serve(viewer)
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """Show a run folder (finished or stopped) in the browser viewer."""
    from octosplat.view.commands import view_run_folder

    return view_run_folder(args.run_dir, args.host, args.port, args.seconds)


def _print_metrics(metrics: dict, out: str) -> None:
    keys = (
        "f1",
        "precision",
        "recall",
        "chamfer_m",
        "psnr",
        "miou",
        "count_accuracy",
        "volume_accuracy",
        "num_gaussians",
        "viewpoints",
    )
    parts = [
        f"{k} {metrics[k]:.4g}" if isinstance(metrics.get(k), float) else f"{k} {metrics.get(k)}"
        for k in keys
        if k in metrics
    ]
    print(f"run folder: {out}")
    if parts:
        print("  " + ", ".join(parts))
    spv = metrics.get("seconds_per_viewpoint", {}).get("total")
    if spv is not None:
        print(f"  {spv:.2f} s per viewpoint, peak memory {metrics.get('peak_memory_mb')} MB")


def cmd_replay(args: argparse.Namespace) -> int:
    """Map a recorded bag offline with any pipeline (the backbone comparison protocol)."""
    from octosplat.config import load_config
    from octosplat.pipeline.replay import replay

    overrides = list(args.set)
    if args.holdout_every is not None:
        overrides.append(f"bag.holdout_every={args.holdout_every}")
    cfg = load_config(args.config, overrides)
    out = args.out or cfg.output.dir
    _print_metrics(replay(args.bag, cfg, out), out)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """Reproduce the paper's tables on the embedded benchmark."""
    from octosplat.pipeline.bench import bench, parse_scenes
    from octosplat.pipeline.bench_report import targets

    scenes = parse_scenes(args.scene) if args.scene else args.scenes
    data = bench(
        args.out,
        scenes=scenes,
        configs=args.configs,
        timeout=args.timeout,
        protocol=args.protocol,
        workers=args.workers,
        executor=args.executor,
        address=args.address,
        only=[k.strip() for k in args.only.split(",") if k.strip()] if args.only else None,
    )
    print(f"bench: {args.out}/bench.json, {args.out}/report.md")
    if data["failed"]:
        print(f"  {len(data['failed'])} experiment(s) failed; bench.json lists them under 'failed'")
    for claim, ok, detail in targets(data):
        mark = {True: "met", False: "NOT met", None: "not measured"}[ok]
        print(f"  [{mark}] {claim}: {detail}")
    return 0


def cmd_new_plugin_backbone(args: argparse.Namespace) -> int:
    """Write a pip-installable backbone plugin that maps and passes the conformance kit."""
    from octosplat.scaffold import new_backbone_plugin

    folder = new_backbone_plugin(args.name, args.dir)
    print(f"wrote {folder}")
    print(f"  pip install -e {folder}  &&  python -m octosplat.splat.conformance {args.name}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser, including sub-commands added by plugins."""
    parser = argparse.ArgumentParser(
        prog="octosplat", description="Active semantic 3D mapping for horticultural robots."
    )
    parser.add_argument("--version", action="version", version=f"octosplat {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="More logging (-vv: debug).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("plugins", help="List installed plugins and what they register.")
    p.add_argument("--json", action="store_true", help="Print JSON.")
    p.add_argument(
        "--check", action="store_true", help="Also import and check every registered component (slower)."
    )
    p.set_defaults(func=cmd_plugins)

    cfg = sub.add_parser("config", help="Show, validate or describe pipeline configs.")
    csub = cfg.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = csub.add_parser("show", help="Print the resolved config.")
    show.add_argument("config", help="Pipeline YAML file.")
    show.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="Override a value.")
    show.set_defaults(func=cmd_config_show)
    val = csub.add_parser("validate", help="Validate configs.")
    val.add_argument("config", nargs="+", help="Pipeline YAML file(s).")
    val.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="Override a value.")
    val.set_defaults(func=cmd_config_validate)
    sch = csub.add_parser("schema", help="Print the JSON Schema of pipeline configs.")
    sch.add_argument("--out", help="Write to this file instead of stdout.")
    sch.set_defaults(func=cmd_config_schema)

    r = sub.add_parser("run", help="Run active mapping on a pipeline (or resume a run).")
    r.add_argument("config", nargs="?", help="Pipeline YAML file.")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="Override a value.")
    r.add_argument("--out", help="Run folder (default: output.dir of the config).")
    r.add_argument("--resume", metavar="DIR", help="Continue the run in DIR from its last checkpoint.")
    r.add_argument("--record", metavar="BAG", help="Record every observation to a rosbag2/MCAP bag.")
    r.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="Show a progress bar (default: on a terminal).",
    )
    r.add_argument(
        "--view",
        action="store_true",
        help="Serve a live map viewer in the browser (pip install 'octosplat[view]').",
    )
    r.add_argument(
        "--view-host", default="127.0.0.1", help="Interface the viewer serves on (default 127.0.0.1)."
    )
    r.add_argument("--view-port", type=int, default=8080, metavar="P", help="Viewer port (default 8080).")
    r.set_defaults(func=cmd_run)

    vw = sub.add_parser(
        "view", help="Show a run folder in the browser viewer (pip install 'octosplat[view]')."
    )
    vw.add_argument("run_dir", metavar="RUN_DIR", help="Run folder written by octosplat run.")
    vw.add_argument("--host", default="127.0.0.1", help="Interface to serve on (default 127.0.0.1).")
    vw.add_argument("--port", type=int, default=8080, help="Port (default 8080; the next free one if busy).")
    vw.add_argument(
        "--seconds", type=float, default=None, help="Serve this long, then exit (default: until Ctrl-C)."
    )
    vw.set_defaults(func=cmd_view)

    rp = sub.add_parser("replay", help="Map a recorded rosbag2/MCAP bag offline with a pipeline.")
    rp.add_argument("bag", help="Bag folder or .mcap file.")
    rp.add_argument("--config", required=True, help="Pipeline YAML file (its scene gives the ground truth).")
    rp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="Override a value.")
    rp.add_argument("--out", help="Run folder (default: output.dir of the config).")
    rp.add_argument(
        "--holdout-every",
        type=int,
        default=None,
        metavar="N",
        help="Keep every N-th frame out of mapping and report PSNR, SSIM, depth L1 and mIoU on those frames.",
    )
    rp.set_defaults(func=cmd_replay)

    b = sub.add_parser("bench", help="Reproduce the paper's tables on the embedded benchmark.")
    b.add_argument(
        "--scenes", type=int, default=1, help="Scenes (of 30: rows 1-6 x replicas 1-5); 30 = full."
    )
    b.add_argument(
        "--scene", help="Explicit scenes instead of --scenes: rows '2-6', or 'ROW:REPLICA,...' (2:1,5:3)."
    )
    b.add_argument(
        "--protocol",
        choices=("active", "fixed"),
        default="active",
        help="active: every condition its own active loop (the paper's); fixed: one recorded trajectory "
        "per scene, every condition mapped on it with the noise drawn again (paired comparisons).",
    )
    b.add_argument(
        "--only",
        help="Run only these experiments besides the recordings, as name@condition keys "
        "(e.g. sgs_ours@seg/none,sgs@seg/depth); bench.json covers what the folder holds of them.",
    )
    b.add_argument("--out", default="runs/bench", help="Bench folder (finished experiments are reused).")
    b.add_argument("--configs", help="Folder with bench.yaml and bench_octomap_*.yaml (default: configs/).")
    b.add_argument("--timeout", type=float, default=None, help="Seconds allowed per experiment.")
    b.add_argument(
        "--workers", type=int, default=1, help="Experiments at once on this machine (serial executor)."
    )
    b.add_argument(
        "--executor",
        choices=("serial", "ray"),
        default="serial",
        help="serial: this machine; ray: each experiment a Ray task (pip install 'octosplat[cluster]').",
    )
    b.add_argument(
        "--address",
        help="Ray cluster for --executor ray ('auto', HOST:PORT; default: this machine's, else a new one).",
    )
    b.set_defaults(func=cmd_bench)

    doc = sub.add_parser("doctor", help="Check the environment; --build compiles the CPU kernels.")
    doc.add_argument("--build", action="store_true", help="Compile every CPU kernel now.")
    doc.set_defaults(func=cmd_doctor)

    new = sub.add_parser("new-plugin", help="Write a new plugin distribution to start from.")
    nsub = new.add_subparsers(dest="plugin_kind", metavar="KIND", required=True)
    nbb = nsub.add_parser("backbone", help="A splatting backbone that maps and passes the conformance kit.")
    nbb.add_argument("name", metavar="NAME", help="Its registry name (YAML backbone.type), e.g. my_blobs.")
    nbb.add_argument("--dir", help="Folder to write (default: ./octosplat-NAME); must not exist yet.")
    nbb.set_defaults(func=cmd_new_plugin_backbone)

    from octosplat.plugins import get_registry

    get_registry().add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``octosplat`` console script."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.verbose:
            logging.getLogger().setLevel(logging.DEBUG if args.verbose > 1 else logging.INFO)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        return int(args.func(args) or 0)
    except OctoSplatError as e:
        print(f"error: {e}" if "\n" not in str(e) else f"error:\n{e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
