"""Build and load the compiled CPU kernels (C++ torch extensions) on first use.

Kernels are compiled with the machine's C++ compiler through ``torch.utils.cpp_extension``
(ninja), once per source version, into a cache folder; later processes load the cached
library. ``octosplat doctor --build`` compiles them ahead of time. This module only builds and
picks; callers keep a pure-PyTorch reference to fall back to when a build is impossible.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import platform
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

log = logging.getLogger(__name__)

_LOCK = threading.Lock()
_LOADED: dict[str, Any] = {}
_FAILED: dict[str, str] = {}
_FELL_BACK: set[str] = set()
NativeT = TypeVar("NativeT")
ReferenceT = TypeVar("ReferenceT")


def cache_root() -> Path:
    """Folder the compiled kernels live in (``OCTOSPLAT_CACHE`` or ``~/.cache/octosplat``)."""
    root = os.environ.get("OCTOSPLAT_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "octosplat"


def _cflags() -> list[str]:
    flags = ["-O3", "-std=c++17", "-fopenmp", "-DNDEBUG"]
    machine = platform.machine().lower()
    if machine in ("x86_64", "amd64") and os.environ.get("OCTOSPLAT_NATIVE_ARCH", "1") == "1":
        flags.append("-march=native")
    elif machine in ("aarch64", "arm64"):
        flags.append("-mcpu=native")
    return flags


def load_extension(
    name: str, sources: list[Path], verbose: bool = False, headers: Sequence[Path] = ()
) -> Any:
    """Compile (if needed) and import the extension ``name`` built from ``sources``.

    The build folder is keyed by a hash of the sources, the ``headers`` they include (not
    compiled on their own), the compiler flags, the Python and the torch versions, so an edited
    kernel or header is rebuilt and an unchanged one is loaded from cache.

    Raises:
        RuntimeError: when the compiler or ninja is missing or compilation fails; the message
            carries the compiler output's last lines.
    """
    with _LOCK:
        if name in _LOADED:
            return _LOADED[name]
        if name in _FAILED:
            raise RuntimeError(_FAILED[name])
        import torch
        from torch.utils import cpp_extension

        digest = hashlib.sha256()
        for src in [*sources, *headers]:
            digest.update(Path(src).read_bytes())
        flags = _cflags()
        digest.update(" ".join(flags).encode())
        digest.update(f"{sys.version_info[:2]}{torch.__version__}{platform.machine()}".encode())
        tag = digest.hexdigest()[:12]
        build_dir = cache_root() / "ext" / f"{name}_{tag}"
        build_dir.mkdir(parents=True, exist_ok=True)
        try:
            with _build_lock(build_dir):
                module = cpp_extension.load(
                    name=f"{name}_{tag}",
                    sources=[str(s) for s in sources],
                    extra_cflags=flags,
                    extra_ldflags=["-fopenmp"],
                    build_directory=str(build_dir),
                    verbose=verbose,
                )
        except Exception as e:  # compiler missing, ninja missing, or a build error
            text = str(e).strip().splitlines()
            msg = f"building the {name} kernel failed: " + " | ".join(text[-8:])
            _FAILED[name] = msg
            raise RuntimeError(msg) from e
        _LOADED[name] = module
        return module


def native_or_reference(
    kind: str,
    native_backend: Callable[[], NativeT],
    reference_backend: Callable[[], ReferenceT],
    fallback_warning: str,
    logger: logging.Logger = log,
) -> NativeT | ReferenceT:
    """``reference_backend()`` when ``kind`` is ``"reference"``, else ``native_backend()``.

    A native backend that raises RuntimeError (its kernel cannot be built, or fails a check) is
    replaced by the reference, with ``"<fallback_warning>: <error>"`` logged on ``logger`` the
    first time that warning comes up in the process.
    """
    if kind == "reference":
        return reference_backend()
    try:
        return native_backend()
    except RuntimeError as e:
        if fallback_warning not in _FELL_BACK:
            logger.warning("%s: %s", fallback_warning, e)
            _FELL_BACK.add(fallback_warning)
        return reference_backend()


class OptionalKernel:
    """A compiled kernel with a slower pure-Python path beside it: built on first use, or None
    where it cannot be built (the reason kept in :attr:`error` and logged once as
    ``"<unavailable>: <error>"``). Registers its build with ``octosplat doctor``."""

    def __init__(
        self, name: str, sources: list[Path], unavailable: str, logger: logging.Logger = log
    ) -> None:
        self.name, self.sources, self.unavailable, self.logger = name, sources, unavailable, logger
        self.error = ""
        self._loaded: list[Any] = []
        register_kernel(name, self.build)

    def build(self) -> Any:
        """Compile (or load from the cache) the kernel; raises RuntimeError when it cannot."""
        return load_extension(self.name, self.sources)

    def get(self) -> Any | None:
        """The loaded kernel, or None when it cannot be built."""
        if not self._loaded:
            try:
                self._loaded.append(self.build())
            except RuntimeError as e:
                self.logger.warning("%s: %s", self.unavailable, e)
                self.error = str(e)
                self._loaded.append(None)
        return self._loaded[0]


@contextlib.contextmanager
def _build_lock(build_dir: Path) -> Iterator[None]:
    """Hold an OS file lock on ``build_dir`` while torch builds or loads the kernel there.

    torch's own build lock is a plain ``lock`` file that a killed build leaves behind, after which
    every later process waits for it forever. The OS lock is released when its holder dies, so
    whoever holds it knows no live process is building, and removes a stale ``lock`` file first.
    """
    import fcntl

    with open(build_dir / "octosplat.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            stale = build_dir / "lock"
            if stale.exists():
                log.warning("removing a stale build lock left by a killed build: %s", stale)
                stale.unlink(missing_ok=True)
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


# Modules that own compiled kernels; each calls register_kernel() when imported.
KERNEL_MODULES = (
    "octosplat.splat.rasterizer.cpu",
    "octosplat.splat.losses",
    "octosplat.occupancy.kernels",
    "octosplat.occupancy.octree_access",
    "octosplat.sim.render",
    "octosplat_surfel2d.rasterizer.cpu",
)
_KERNELS: dict[str, Any] = {}


def register_kernel(name: str, build: Any) -> None:
    """Make ``build()`` (which compiles and loads kernel ``name``) known to ``octosplat doctor``."""
    _KERNELS[name] = build


def registered_kernels() -> dict[str, Any]:
    """Kernel name -> build function, after importing every module that owns kernels."""
    import importlib

    for module in KERNEL_MODULES:
        try:
            importlib.import_module(module)
        except ImportError as e:
            log.debug("kernel module %s not importable: %s", module, e)
    return dict(_KERNELS)
