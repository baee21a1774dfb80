"""The fast finiteness test agrees with the element-wise definition, overflow included."""

from __future__ import annotations

import pytest
import torch

from octosplat.splat.finite import all_finite, all_finite_reference


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
def test_agrees_with_elementwise_test_on_random_tensors(dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(0)
    for trial in range(200):
        t = torch.randn(int(torch.randint(1, 300, (1,), generator=gen)), 3, generator=gen).to(dtype)
        kind = trial % 5
        i = int(torch.randint(0, t.numel(), (1,), generator=gen))
        if kind == 1:
            t.view(-1)[i] = float("nan")
        elif kind == 2:
            t.view(-1)[i] = float("inf")
        elif kind == 3:
            t.view(-1)[i] = -float("inf")
        elif kind == 4:  # both infinities: the sum is NaN, the answer is still "not finite"
            t.view(-1)[i] = float("inf")
            t.view(-1)[(i + 1) % t.numel()] = -float("inf")
        assert all_finite(t) == all_finite_reference(t) == (kind == 0)


def test_a_sum_that_overflows_is_still_finite() -> None:
    huge = torch.full((8,), 3e38, dtype=torch.float32)
    assert not bool(torch.isfinite(huge.sum()))  # the fast path fails ...
    assert all_finite(huge)  # ... and the exact test decides
    assert all_finite(torch.full((4,), 60000.0, dtype=torch.float16))


def test_several_tensors_none_empty_and_integer() -> None:
    ok = torch.ones(5, requires_grad=True)
    bad = torch.tensor([1.0, float("nan")])
    assert all_finite(ok, None, torch.empty(0), torch.arange(3))
    assert not all_finite(ok, bad)
    assert not all_finite(None, bad, ok)
    assert all_finite()


def test_store_rejects_and_reports_non_finite_values() -> None:
    from octosplat.core.errors import ValidationError
    from octosplat.splat.store import FieldSpec, GaussianStore

    store = GaussianStore({"means": FieldSpec((3,), lr=0.01)})
    store.add({"means": torch.zeros(4, 3)})
    with pytest.raises(ValidationError, match="rows.means"):
        store.add({"means": torch.tensor([[0.0, float("inf"), 0.0]])})
    store["means"].data[2, 1] = float("nan")
    assert store.nonfinite_fields() == ["means"]
    store["means"].grad = torch.zeros(4, 3)
    assert store.gradients_finite()
    store["means"].grad[1, 0] = float("inf")
    assert not store.gradients_finite()
