"""The surfel2d backbone: conformance kit, initialisation from depth, surfel normals on a tilted
plane, the 2DGS regularisers as loss terms, semantics under robust mapping, checkpoints, pruning,
PLY export and the whole smoke pipeline."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.interfaces import BuildContext
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass
from octosplat.plugins import get_registry
from octosplat.splat.conformance import NO_PRUNING, BackboneConformance
from octosplat.splat.export import FLAT_LOG_SCALE, read_gaussian_ply, read_ply
from octosplat.splat.objective import LossTerm
from octosplat_surfel2d.backbone import SurfelBackbone, map_mean
from octosplat_surfel2d.initialization import depth_normals, rotmat_to_quat, surfel_frames

ROOT = Path(__file__).resolve().parents[3]

# A plane tilted 40 degrees away from the first camera's axis, 0.45 m in front of it.
PLANE_POINT = np.array([0.0, 0.0, 0.45])
PLANE_NORMAL = np.array([math.sin(math.radians(40.0)), 0.0, -math.cos(math.radians(40.0))])
FRUIT_CENTRE = np.array([0.0, 0.0, 0.45])
FRUIT_RADIUS = 0.06


class TestSurfelConformance(BackboneConformance):
    backbone_name = "surfel2d"


def _surfels(**fields) -> SurfelBackbone:
    cls = get_registry().get("backbone", "surfel2d")
    return cls(cls.Config(**fields), BuildContext(seed=0, device="cpu"))


def plane_frame(T_world_cam: np.ndarray, width: int = 64, height: int = 48, frame_id: int = 0) -> Frame:
    """The tilted plane seen from ``T_world_cam``: exact depth, a checker texture, fruit labels
    inside a disc on the plane, leaf elsewhere (confidence 0.9)."""
    intr = CameraIntrinsics(width, height, 0.9 * width, 0.9 * width, width / 2, height / 2)
    v, u = np.mgrid[0:height, 0:width] + 0.5
    rays_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rays = rays_cam @ R.T
    t = ((PLANE_POINT - o) @ PLANE_NORMAL) / (rays @ PLANE_NORMAL)
    points = o + t[..., None] * rays
    depth = t.astype(np.float32)  # camera z, as rays_cam has z = 1
    checker = (np.floor(points[..., 0] / 0.03) + np.floor(points[..., 1] / 0.03)) % 2
    rgb = np.stack([0.3 + 0.4 * checker, 0.5 + 0.2 * checker, 0.2 + 0.1 * checker], -1)
    fruit = np.linalg.norm(points - FRUIT_CENTRE, axis=-1) < FRUIT_RADIUS
    labels = np.where(fruit, int(SemanticClass.FRUIT), int(SemanticClass.LEAF)).astype(np.int64)
    return Frame(
        rgb=(rgb * 255).astype(np.uint8),
        depth=depth,
        intrinsics=intr,
        T_world_cam=T_world_cam,
        labels=labels,
        confidence=np.full(depth.shape, 0.9, np.float32),
        frame_id=frame_id,
    )


@pytest.fixture(scope="module")
def plane_frames() -> list[Frame]:
    second = look_at(np.array([0.08, -0.03, 0.02]), PLANE_POINT)
    return [plane_frame(np.eye(4), frame_id=0), plane_frame(second, frame_id=1)]


def _angles_deg(backbone: SurfelBackbone) -> np.ndarray:
    """[N] angle of every surfel's disk normal to the plane normal (either sign), degrees."""
    n = backbone.surfel_normals().double().numpy()
    cos = np.clip(np.abs(n @ PLANE_NORMAL), 0.0, 1.0)
    return np.degrees(np.arccos(cos))


# ----------------------------------------------------------------------------- initialisation


def test_depth_normals_of_a_plane_with_an_occluding_edge() -> None:
    K = torch.tensor([[50.0, 0.0, 16.0], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    u = torch.arange(32, dtype=torch.float64).expand(24, 32) + 0.5
    x = (u - 16.0) / 50.0
    n = torch.tensor([0.5, 0.0, -1.0], dtype=torch.float64) / math.sqrt(1.25)
    depth = 0.5 / -(n[0] * x + n[2])  # the plane of normal n through z = 0.5 / 0.894 at x = 0
    depth[:, 20:] = 0.3  # a fronto-parallel occluder on the right
    depth[5, 5] = 0.0  # a hole
    depth[12, 10] = 0.9  # an isolated far pixel
    normals, from_depth = depth_normals(depth, K)
    assert torch.allclose(normals.norm(dim=-1), torch.ones(24, 32, dtype=torch.float64))
    # the plane, up to the occluding edge (one-sided differences there) and beside the hole
    plane = torch.zeros(24, 32, dtype=torch.bool)
    plane[:, :20] = True
    plane[5, 5] = plane[12, 10] = False
    assert bool(from_depth[plane].all())
    assert float((normals[plane] @ n).min()) > 0.9999
    occluder = torch.zeros_like(plane)
    occluder[:, 20:] = True
    assert float(normals[occluder][:, 2].max()) < -0.9999  # facing the camera
    # the isolated pixel has no neighbour on its surface: it faces the camera along its ray
    assert not bool(from_depth[12, 10])
    ray = torch.tensor([(10.5 - 16.0) / 50.0, (12.5 - 12.0) / 50.0, 1.0], dtype=torch.float64)
    assert torch.allclose(normals[12, 10], -ray / ray.norm())


def test_surfel_frames_are_rotations_with_the_normal_as_third_column() -> None:
    g = torch.Generator().manual_seed(0)
    normals = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=1)
    rays = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=1)
    rays[:10] = -normals[:10]  # face-on disks: the tangent falls back to a world axis
    R, stretch = surfel_frames(normals, rays)
    eye = torch.eye(3, dtype=torch.float64).expand(500, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(500, dtype=torch.float64))
    assert torch.equal(R[:, :, 2], normals)
    assert torch.allclose(stretch[:10], torch.ones(10, dtype=torch.float64))
    cos = (rays * normals).sum(-1).abs()
    assert torch.allclose(stretch, 1.0 / cos.clamp(min=0.5))
    q = rotmat_to_quat(R)
    from octosplat.splat.rasterizer.reference import quat_to_rotmat

    assert torch.allclose(quat_to_rotmat(q), R, atol=1e-12) and bool((q[:, 0] >= 0).all())


def test_initial_surfels_sit_on_the_plane_facing_its_normal(plane_frames) -> None:
    backbone = _surfels(downscale=1)
    added = backbone.add_frame(plane_frames[0])
    keyframe = backbone.keyframes[0]
    assert added == keyframe.num_valid_depth == 64 * 48
    means = backbone.store["means"].detach().double().numpy()
    assert np.abs((means - PLANE_POINT) @ PLANE_NORMAL).max() < 1e-5
    angles = _angles_deg(backbone)
    assert np.percentile(angles, 99) < 1.0, np.percentile(angles, [50, 99, 100])
    # scales: the pixel's footprint z / f across the tilt, stretched by 1 / |cos| (at most 2)
    # of the ray-to-normal angle along it (the camera is the world frame here)
    k = keyframe.camera.intrinsics
    z = keyframe.depth.flatten().double()
    scales = torch.exp(backbone.store["log_scales"].detach()).double()
    assert torch.allclose(scales[:, 1], z / (0.5 * (k.fx + k.fy)), rtol=1e-5)
    rays = torch.nn.functional.normalize(backbone.store["means"].detach().double(), dim=1)
    cos = (rays @ torch.from_numpy(PLANE_NORMAL)).abs()
    assert torch.allclose(scales[:, 0] / scales[:, 1], 1.0 / cos.clamp(min=0.5), rtol=1e-3)
    assert float(cos.min()) < 0.5 < 0.9 < float(cos.max())  # both regimes occur
    assert torch.allclose(torch.sigmoid(backbone.store["logit_opacities"]), torch.full((added,), 0.5))
    # semantics as SGS: the pixel's label in the semantic colour encoding
    fruit = backbone.store["source_label"] == int(SemanticClass.FRUIT)
    assert 0 < int(fruit.sum()) < added
    assert torch.equal(backbone.class_labels(), backbone.store["source_label"])


# ----------------------------------------------------------------------------- normals on a plane


def test_a_tilted_plane_seen_twice_keeps_surfel_normals_on_the_plane_normal(plane_frames) -> None:
    # initialised within 0.1 degree; Adam's steps (about lr = 1e-3 per quaternion component per
    # step, whatever the gradient) then let them wander a few degrees in 30 steps (measured:
    # median 3.0, 90th percentile 4.7 degrees)
    backbone = _surfels(downscale=1, pruning=NO_PRUNING)
    backbone.add_frame(plane_frames[0])
    stats = backbone.optimize(15)
    added = backbone.add_frame(plane_frames[1])
    assert added < 0.2 * backbone.num_gaussians  # the second view mostly sees mapped surface
    stats = backbone.optimize(15)
    assert stats["loss/normal"] < 0.1, stats
    angles = _angles_deg(backbone)
    assert np.median(angles) < 4.0 and np.percentile(angles, 90) < 6.0, np.percentile(angles, [50, 90])
    out = backbone.render(plane_frames[1].intrinsics, plane_frames[1].T_world_cam)
    covered = out.alpha > 0.9
    assert covered.mean() > 0.8
    assert np.median(np.abs(out.depth - plane_frames[1].depth)[covered]) < 0.005


def _misaligned(plane_frames, normal_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Angles to the plane normal of surfels turned to face the camera (40 degrees off), before
    and after 40 mapping steps with the given normal-consistency weight."""
    backbone = _surfels(
        downscale=1,
        pruning=NO_PRUNING,
        lr={"quats": 0.01},
        loss={"normal": normal_weight},
    )
    backbone.add_frame(plane_frames[0])
    facing = torch.tensor([[0.0, 1.0, 0.0, 0.0]]).expand(backbone.num_gaussians, 4)  # normal -z
    backbone.store.set_values("quats", facing.clone())
    before = _angles_deg(backbone)
    backbone.optimize(40)
    return before, _angles_deg(backbone)


def test_normal_consistency_turns_misaligned_surfels_towards_the_surface(plane_frames) -> None:
    # measured: median 40 -> 13 degrees with the term, 40 -> 25 without it
    before, with_term = _misaligned(plane_frames, normal_weight=0.05)
    _, without_term = _misaligned(plane_frames, normal_weight=0.0)
    assert np.allclose(before, 40.0, atol=0.01)
    assert np.median(with_term) < 25.0, np.median(with_term)
    assert np.median(with_term) < np.median(without_term) - 8.0, (
        np.median(with_term),
        np.median(without_term),
    )


# ----------------------------------------------------------------------------- loss terms


def test_regularisers_are_named_terms_with_their_weights(plane_frames) -> None:
    backbone = _surfels(downscale=1, loss={"normal": 0.2, "distortion": 3.0})
    backbone.add_frame(plane_frames[0])
    terms = backbone.loss_terms(backbone.mapping_targets(0))
    assert {"color", "depth", "semantic", "normal", "distortion"} <= set(terms)
    assert terms["normal"].weight == 0.2 and terms["distortion"].weight == 3.0
    assert terms["normal"].target_key is None and terms["normal"].alpha is None
    stats = backbone.optimize(2)
    assert stats["loss/normal"] > 0.0 and stats["loss/distortion"] > 0.0
    # defaults: 2DGS's normal weight; no distortion term computed at weight 0
    default = _surfels(downscale=1)
    assert default.config.loss.normal == 0.05 and default.config.loss.distortion == 0.0
    default.add_frame(plane_frames[0])
    stats = default.optimize(1)
    assert "loss/normal" in stats and "loss/distortion" not in stats


def test_robust_mapping_leaves_the_regularisers_alone(plane_frames) -> None:
    backbone = _surfels(downscale=1, mixins=["robust_mapping"])
    backbone.add_frame(plane_frames[0])
    targets = backbone.mapping_targets(0)
    terms = backbone.loss_terms(targets)
    normal_mask = terms["normal"].mask.clone()
    for mixin in backbone.mixins:
        mixin.configure_losses(backbone, terms, targets)
    assert terms["normal"].weight == 0.05 and torch.equal(terms["normal"].mask, normal_mask)
    assert terms["color"].weight == backbone.mixins[0].config.lambda_color


def test_a_loss_term_without_a_target_needs_a_function() -> None:
    values = torch.tensor([[1.0, 3.0], [5.0, 7.0]])
    mask = torch.tensor([[True, False], [True, False]])
    assert float(map_mean(values, None, mask, None)) == 3.0
    assert float(map_mean(values, None, None, torch.full((2, 2), 0.5))) == 2.0
    assert float(map_mean(values, None, torch.zeros_like(mask), None)) == 0.0
    with pytest.raises(ValidationError, match="target_key"):
        LossTerm(1.0, "normal_error", None)


# ----------------------------------------------------------------------------- semantics, state


def test_robust_mapping_moves_neutral_semantics_to_the_labels(plane_frames) -> None:
    # the semantic rate of configs/base.yaml (the paper authors'), with evidence-scaled steps
    backbone = _surfels(downscale=1, mixins=["robust_mapping"], pruning=NO_PRUNING, lr={"semantics": 0.02})
    backbone.add_frame(plane_frames[0])
    assert bool((backbone.class_labels() == -1).all())  # neutral: uncertain
    backbone.optimize(30)
    probs = backbone.semantic_probs()
    own = probs.gather(1, backbone.store["source_label"][:, None])[:, 0]
    assert float(own.mean()) > 0.5, float(own.mean())
    fruit = backbone.store["source_label"] == int(SemanticClass.FRUIT)
    labels = backbone.class_labels()
    assert float((labels[fruit] == int(SemanticClass.FRUIT)).float().mean()) > 0.6
    assert float((labels[~fruit] == int(SemanticClass.LEAF)).float().mean()) > 0.6


def test_checkpoint_file_round_trip_resumes_identically(plane_frames, tmp_path) -> None:
    first = _surfels(downscale=2)
    first.add_frame(plane_frames[0])
    first.optimize(4)
    path = tmp_path / "state.pt"
    torch.save(first.state_dict(), path)
    second = _surfels(downscale=2, seed=123)
    second.load_state_dict(torch.load(path, weights_only=False))
    for name in first.store:
        assert torch.equal(first.store[name].detach(), second.store[name].detach()), name
    assert second.store["quats"].shape[1] == 4 and second.store["log_scales"].shape[1] == 2
    for backbone in (first, second):
        backbone.add_frame(plane_frames[1])
        backbone.optimize(4)
    for name in first.store:
        assert torch.allclose(first.store[name].detach(), second.store[name].detach()), name
    sgs = get_registry().get("backbone", "sgs")
    with pytest.raises(ValidationError, match="surfel2d"):
        sgs(sgs.Config()).load_state_dict(torch.load(path, weights_only=False))


# ----------------------------------------------------------------------------- pruning, config


def test_pruning_reads_opacity_and_the_larger_tangent_scale(plane_frames) -> None:
    backbone = _surfels(downscale=2)
    backbone.add_frame(plane_frames[0])
    limit = backbone.config.pruning.max_scale_ratio * backbone.scene_radius
    scales = torch.full((backbone.num_gaussians, 2), math.log(0.5 * limit))
    scales[0, 0] = math.log(1.5 * limit)  # only the first tangent is too large
    scales[1, 1] = math.log(1.5 * limit)
    backbone.store.set_values("log_scales", scales)
    opacity = torch.zeros(backbone.num_gaussians)
    opacity[2] = -10.0  # sigmoid 4.5e-5 < 0.005
    backbone.store.set_values("logit_opacities", opacity)
    mask = backbone.standard_prune_mask()
    assert mask[:3].all() and not mask[3:].any()


def test_config_accepts_the_surfel_rasterizer_backends_only() -> None:
    cls = get_registry().get("backbone", "surfel2d")
    with pytest.raises(Exception, match="raster_backend"):
        cls.Config(raster_backend="cuda")
    assert cls.Config(raster_backend="gsplat").raster_backend == "gsplat"
    config = cls.Config()
    assert config.near_plane == 0.05 and config.lr.quats == 1e-3 and config.lr.scales == 1e-3
    with pytest.raises(Exception, match="near_plane"):
        cls.Config(near_plane=0.0)


def test_near_plane_hides_surfels_nearer_than_it(plane_frames) -> None:
    frame = plane_frames[0]
    far = _surfels(downscale=2, near_plane=0.05)
    near = _surfels(downscale=2, near_plane=float(frame.depth.max()) + 0.01)
    for backbone in (far, near):
        backbone.add_frame(frame)
    assert far.render(frame.intrinsics, frame.T_world_cam).alpha.max() > 0.5
    assert near.render(frame.intrinsics, frame.T_world_cam).alpha.max() == 0.0


def test_doctor_knows_the_surfel_kernel() -> None:
    from octosplat.core import native
    from octosplat_surfel2d.rasterizer import cpu

    assert "octosplat_surfel2d.rasterizer.cpu" in native.KERNEL_MODULES
    assert cpu.KERNEL_NAME in native.registered_kernels()


# ----------------------------------------------------------------------------- the pipeline


def test_smoke_pipeline_with_surfels_writes_a_two_scale_ply(tmp_path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "octosplat.cli",
            "run",
            str(ROOT / "configs" / "smoke.yaml"),
            "--set",
            "backbone.type=surfel2d",
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "type: surfel2d" in (out / "config.yaml").read_text()
    raw = read_ply(out / "gaussians.ply")
    ply = read_gaussian_ply(out / "gaussians.ply")
    assert len(ply.means) > 1000
    assert {"scale_0", "scale_1", "rot_3", "semantic_0"} <= set(raw.dtype.names)
    assert np.all(ply.log_scales[:, 2] == np.float32(FLAT_LOG_SCALE))  # a flat disk: two scales
    assert np.all(ply.log_scales[:, :2] > -12.0) and np.ptp(ply.log_scales[:, 0]) > 0.1
    quats = ply.quats / np.linalg.norm(ply.quats, axis=1, keepdims=True)
    assert np.abs(quats[:, 0]).mean() < 0.95  # rotated disks, not identity rotations
