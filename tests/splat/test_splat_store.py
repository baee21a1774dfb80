"""GaussianStore: rows stay aligned, Adam state survives add/remove exactly, state round-trips."""

from __future__ import annotations

import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.splat.store import FieldSpec, GaussianStore

LR_MEANS, LR_COLORS = 1e-2, 5e-2


def _store(fused: bool | None = None) -> GaussianStore:
    return GaussianStore(
        {
            "means": FieldSpec((3,), lr=LR_MEANS),
            "colors": FieldSpec((3,), lr=LR_COLORS),
            "birth": FieldSpec((), torch.int64),
        },
        fused=fused,
    )


def _rows(n: int, seed: int, birth: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "means": torch.randn(n, 3, generator=g),
        "colors": torch.rand(n, 3, generator=g),
        "birth": torch.full((n,), birth, dtype=torch.int64),
    }


def _loss(store: GaussianStore, target: torch.Tensor) -> torch.Tensor:
    """A per-row separable loss, so each row's trajectory depends only on its own values."""
    return ((store["means"] - target[: len(store)]) ** 2).sum() + (store["colors"] ** 3).sum()


def _train(store: GaussianStore, target: torch.Tensor, steps: int) -> None:
    for _ in range(steps):
        _loss(store, target).backward()
        store.step()
        store.zero_grad()


def _moments(store: GaussianStore, name: str) -> tuple[torch.Tensor, torch.Tensor]:
    state = store.optimizer.state[store[name]]
    return state["exp_avg"], state["exp_avg_sq"]


def test_add_returns_indices_and_keeps_buffers_aligned() -> None:
    store = _store()
    assert len(store) == 0
    first = store.add(_rows(4, 0, birth=1))
    second = store.add(_rows(3, 1, birth=2))
    assert first.tolist() == [0, 1, 2, 3] and second.tolist() == [4, 5, 6]
    assert store["birth"].tolist() == [1, 1, 1, 1, 2, 2, 2]
    assert store.parameter_names == ["means", "colors"] and store.buffer_names == ["birth"]
    assert isinstance(store["means"], torch.nn.Parameter) and not isinstance(
        store["birth"], torch.nn.Parameter
    )


@pytest.mark.parametrize("fused", [False, True])
def test_optimizer_survives_add_and_new_rows_get_zero_moments(fused: bool) -> None:
    store = _store(fused)
    store.add(_rows(5, 0))
    target = torch.randn(8, 3)
    _train(store, target, 3)
    optimizer = store.optimizer
    before_m, before_v = (t.clone() for t in _moments(store, "means"))
    store.add(_rows(3, 1))
    assert store.optimizer is optimizer
    m, v = _moments(store, "means")
    assert torch.equal(m[:5], before_m) and torch.equal(v[:5], before_v)
    assert torch.count_nonzero(m[5:]) == 0 and torch.count_nonzero(v[5:]) == 0
    # The first update of a new row is plain Adam from zero moments with the group's step count.
    old = store["means"].detach().clone()
    _loss(store, target).backward()
    grad = store["means"].grad[5:].clone()
    store.step()
    step = float(store.optimizer.state[store["means"]]["step"])
    m_hat = 0.1 * grad / (1 - 0.9**step)
    v_hat = 0.001 * grad**2 / (1 - 0.999**step)
    expected = old[5:] - LR_MEANS * m_hat / (v_hat.sqrt() + 1e-15)
    assert torch.allclose(store["means"].detach()[5:], expected, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("fused", [False, True])
def test_remove_slices_moments_so_kept_rows_train_as_if_alone(fused: bool) -> None:
    target = torch.randn(10, 3)
    rows = _rows(10, 3)
    keep = torch.tensor([True, False, True, True, False, False, True, True, False, True])
    full = _store(fused)
    full.add(rows)
    _train(full, target, 4)
    optimizer = full.optimizer
    assert full.remove(~keep) == int((~keep).sum())
    assert full.optimizer is optimizer and len(full) == int(keep.sum())
    _train(full, target[keep], 5)
    # Reference: the kept rows alone, with their moments from the same first 4 steps.
    alone = _store(fused)
    alone.add({k: v[keep] for k, v in rows.items()})
    _train(alone, target[keep], 4)
    _train(alone, target[keep], 5)
    assert torch.allclose(full["means"], alone["means"], rtol=1e-6, atol=1e-7)
    assert torch.allclose(full["colors"], alone["colors"], rtol=1e-6, atol=1e-7)
    m_full, _ = _moments(full, "means")
    m_alone, _ = _moments(alone, "means")
    assert torch.allclose(m_full, m_alone, rtol=1e-6, atol=1e-9)


def test_remove_nothing_rebuilds_nothing() -> None:
    store = _store()
    store.add(_rows(4, 0))
    param = store["means"]
    assert store.remove(torch.zeros(4, dtype=torch.bool)) == 0
    assert store["means"] is param


def test_bad_rows_and_masks_are_rejected_naming_the_field() -> None:
    store = _store()
    rows = _rows(3, 0)
    with pytest.raises(ValidationError, match="missing"):
        store.add({k: v for k, v in rows.items() if k != "birth"})
    with pytest.raises(ValidationError, match="rows.means"):
        store.add({**rows, "means": torch.zeros(3, 2)})
    with pytest.raises(ValidationError, match="row counts"):
        store.add({**rows, "colors": torch.zeros(2, 3)})
    with pytest.raises(ValidationError, match="rows.colors"):
        store.add({**rows, "colors": torch.full((3, 3), float("nan"))})
    store.add(rows)
    with pytest.raises(ValidationError, match="mask"):
        store.remove(torch.zeros(2, dtype=torch.bool))
    with pytest.raises(ValidationError, match="trainable"):
        GaussianStore({"ids": FieldSpec((), torch.int64, lr=1e-3)})


def test_learning_rates_per_field() -> None:
    store = _store()
    store.add(_rows(2, 0))
    assert store.lr("means") == LR_MEANS and store.lr("colors") == LR_COLORS
    store.set_lr("colors", 0.0)
    before = store["colors"].detach().clone()
    _train(store, torch.randn(2, 3), 2)
    assert torch.equal(store["colors"].detach(), before)
    with pytest.raises(KeyError):
        store.lr("birth")


def test_reset_optimizer_forgets_moments_but_keeps_lrs() -> None:
    store = _store()
    store.add(_rows(3, 0))
    store.set_lr("means", 0.123)
    _train(store, torch.randn(3, 3), 2)
    store.reset_optimizer()
    assert store.lr("means") == 0.123
    assert store["means"] not in store.optimizer.state


def test_set_values_resets_the_fields_moments() -> None:
    store = _store()
    store.add(_rows(3, 0))
    _train(store, torch.randn(3, 3), 2)
    store.set_values("colors", torch.full((3, 3), 0.5))
    m, v = _moments(store, "colors")
    assert torch.count_nonzero(m) == 0 and torch.count_nonzero(v) == 0
    assert torch.all(store["colors"] == 0.5)


def test_state_dict_round_trip_continues_identically() -> None:
    target = torch.randn(6, 3)
    a = _store()
    a.add(_rows(6, 0))
    _train(a, target, 3)
    b = _store()
    b.load_state_dict(a.state_dict())
    assert b.state_dict()["lrs"] == a.state_dict()["lrs"]
    _train(a, target, 4)
    _train(b, target, 4)
    assert torch.equal(a["means"], b["means"]) and torch.equal(a["colors"], b["colors"])
    assert torch.equal(a["birth"], b["birth"])


def test_state_dict_of_another_layout_is_rejected() -> None:
    other = GaussianStore({"means": FieldSpec((3,), lr=1e-3)})
    with pytest.raises(ValidationError, match="state.fields"):
        _store().load_state_dict(other.state_dict())


def test_gradient_and_value_checks() -> None:
    store = _store()
    store.add(_rows(2, 0))
    (store["means"].sum() * float("inf")).backward()
    assert not store.gradients_finite()
    store.zero_grad()
    assert store.gradients_finite()
    with torch.no_grad():
        store["colors"][0, 0] = float("nan")
    assert store.nonfinite_fields() == ["colors"]


def test_nbytes_counts_fields_and_adam_state() -> None:
    store = _store()
    store.add(_rows(10, 0))
    assert store.nbytes() == {"fields": 10 * (3 * 4 + 3 * 4 + 8), "adam": 0}
    _train(store, torch.randn(10, 3), 1)
    assert store.nbytes()["adam"] >= 2 * 10 * (3 + 3) * 4


def test_evidence_steps_scale_a_weak_gradient_down_where_adam_would_not() -> None:
    def steps(evidence: bool) -> torch.Tensor:
        store = GaussianStore({"semantics": FieldSpec((3,), lr=0.1)})
        store.add({"semantics": torch.zeros(3, 3)})
        if evidence:
            store.set_evidence_steps("semantics")
        # row 0 strongly supervised, row 1 weakly (1/50 of the pull), row 2 not at all
        weight = torch.tensor([1.0, 0.02, 0.0])[:, None]
        (weight * (store["semantics"] - 1.0).abs()).sum().backward()
        store.step()
        return store["semantics"].detach()[:, 0].clone()

    adam, evidence = steps(False), steps(True)
    assert adam[0] == pytest.approx(0.1) and adam[1] == pytest.approx(0.1)  # Adam: the same step
    assert adam[2] == 0.0 and evidence[2] == 0.0
    assert 0.03 < float(evidence[0]) < 0.1
    assert float(evidence[1]) < 0.05 * float(evidence[0])  # in proportion to its evidence


@pytest.mark.parametrize("cols", [1, 3, 6])
def test_evidence_epsilon_is_the_rms_of_the_nonzero_gradient_rows(cols) -> None:
    store = GaussianStore({"semantics": FieldSpec((cols,), lr=0.1)})
    store.add({"semantics": torch.zeros(500, cols)})
    g = torch.Generator().manual_seed(cols)
    grad = torch.randn(500, cols, generator=g) * (torch.rand(500, 1, generator=g) < 0.3)
    grad[7, 0] = 1e-30  # a row with one tiny entry counts
    grad[9, 0] = 2.0
    grad[9, -1] = float("nan")  # a row with NaN does not (its largest magnitude is NaN)
    store["semantics"].grad = grad
    active = grad.abs().amax(dim=1) > 0
    expected = max(float(grad[active].square().mean().sqrt()), 1e-15)
    assert store._evidence_eps("semantics") == expected
    assert bool(active[7]) and not bool(active[9])
