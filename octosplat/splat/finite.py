"""Fast finiteness checks for the per-iteration guards of the mapping step.

``torch.isfinite(t).all()`` writes an [N, ...] bool tensor and reduces it; on a CPU with 150k
Gaussians that costs more per iteration than the Adam step. A sum is one vectorised pass with no
allocation, and it is exact as a test for "all finite": a NaN anywhere makes the sum NaN, an
infinity makes it infinite or NaN, and a sum of finite values is finite unless it overflows. Only
when the sum is not finite (a bad value, or an overflow of huge finite values) is the exact
element-wise test run, so the answer is always the element-wise one.
"""

from __future__ import annotations

import torch
from torch import Tensor


def all_finite(*tensors: Tensor | None) -> bool:
    """Whether every element of every floating tensor given is finite (None and empty tensors,
    and integer or bool tensors, count as finite). Same answer as ``torch.isfinite(t).all()`` on
    each, at the cost of one sum per tensor when they are finite."""
    for t in tensors:
        if t is None or t.numel() == 0 or not (t.is_floating_point() or t.is_complex()):
            continue
        d = t.detach()
        if bool(torch.isfinite(d.sum())):
            continue
        if not bool(torch.isfinite(d).all()):
            return False
    return True


def all_finite_reference(*tensors: Tensor | None) -> bool:
    """The element-wise definition :func:`all_finite` must agree with (for tests)."""
    return all(
        bool(torch.isfinite(t).all())
        for t in tensors
        if t is not None and t.numel() and (t.is_floating_point() or t.is_complex())
    )
