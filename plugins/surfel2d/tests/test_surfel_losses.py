"""Normal consistency and depth distortion regularisers on rendered surfel images."""

from __future__ import annotations

import math

import torch

from octosplat_surfel2d.losses import (
    depth_distortion_loss,
    depth_to_normals,
    normal_consistency_loss,
    normal_consistency_map,
)
from octosplat_surfel2d.rasterizer import rasterize_surfels

W, H, F = 24, 18, 30.0
K = torch.tensor([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _plane_depth(normal: torch.Tensor, offset: float) -> torch.Tensor:
    """Camera z of the plane n . X = offset along every pixel ray."""
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=torch.float64) + 0.5, torch.arange(W, dtype=torch.float64) + 0.5, indexing="ij"
    )
    rays = torch.stack([(xs - W / 2) / F, (ys - H / 2) / F, torch.ones_like(xs)], dim=-1)
    return offset / (rays @ normal)


def test_depth_normals_of_a_tilted_plane_are_its_normal_facing_the_camera():
    n = torch.tensor([0.0, math.sin(0.5), -math.cos(0.5)], dtype=torch.float64)  # faces the camera
    depth = _plane_depth(n, float(n @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)))
    normals = depth_to_normals(depth, K)
    torch.testing.assert_close(normals[1:-1, 1:-1], n.expand(H - 2, W - 2, 3), atol=1e-9, rtol=0)
    assert float(normals[0].abs().sum() + normals[:, -1].abs().sum()) == 0.0


def test_normal_consistency_is_zero_for_agreeing_normals_and_two_for_opposite_ones():
    n = torch.tensor([0.3, 0.0, -1.0], dtype=torch.float64)
    n = n / n.norm()
    depth = _plane_depth(n, float(n @ torch.tensor([0.0, 0.0, 0.8], dtype=torch.float64)))
    alpha = torch.ones(H, W, dtype=torch.float64)
    agree = normal_consistency_loss(n.expand(H, W, 3), depth, alpha, K)
    oppose = normal_consistency_loss(-n.expand(H, W, 3), depth, alpha, K)
    assert abs(float(agree)) < 1e-9 and abs(float(oppose) - 2.0) < 1e-9
    assert normal_consistency_map(n.expand(H, W, 3), depth, alpha, K).shape == (H, W)


def test_losses_backpropagate_to_the_surfels():
    g = torch.Generator().manual_seed(0)
    n = 40
    means = torch.cat([torch.rand(n, 2, generator=g, dtype=torch.float64) * 0.6 - 0.3,
                       0.8 + 0.1 * torch.rand(n, 1, generator=g, dtype=torch.float64)], dim=1)  # fmt: skip
    params = {
        "means": means.requires_grad_(True),
        "quats": torch.randn(n, 4, generator=g, dtype=torch.float64).requires_grad_(True),
        "scales": torch.full((n, 2), 0.04, dtype=torch.float64).requires_grad_(True),
        "opacities": torch.full((n,), 0.7, dtype=torch.float64).requires_grad_(True),
        "features": torch.zeros(n, 0, dtype=torch.float64),
    }
    out = rasterize_surfels(**params, viewmat=torch.eye(4, dtype=torch.float64), K=K, width=W, height=H,
                            backend="reference")  # fmt: skip
    loss = normal_consistency_loss(out.normals, out.expected_depth(), out.alpha, K) + depth_distortion_loss(
        out.distortion
    )
    loss.backward()
    for k in ("means", "quats", "scales", "opacities"):
        assert float(params[k].grad.abs().sum()) > 0, k
    assert float(depth_distortion_loss(out.distortion.detach())) > 0
