"""The Gaussian store: named per-Gaussian tensors, trainable ones optimised by one Adam optimiser.

Rows are Gaussians. Adding rows gives the new rows zero Adam moments; removing rows slices the
moments; the optimiser object survives both. It holds tensors only: no rendering, no losses.

Every field has a trailing shape and dtype fixed when the store is created, so a malformed row
block is rejected with the field's name. Trainable fields ("parameters") each form one Adam
parameter group with their own learning rate; the others ("buffers": birth frame, ids, ...) are
kept row-aligned with them on every add and remove.

Adam bookkeeping follows 3DGS / gsplat: the step counter is per parameter group, so rows added
later share it and take their first steps with the bias correction of the group (the moments
themselves start at zero).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.splat.finite import all_finite

log = logging.getLogger(__name__)


def _row_peak(a: Tensor) -> Tensor:
    """[N] ``a.amax(dim=1)`` of [N, K] ``a`` (NaN propagates alike); for a few columns as an
    element-wise maximum of the columns, which is faster than the reduction kernel."""
    if a.shape[1] > 4:
        return a.amax(dim=1)
    peak = a[:, 0]
    for j in range(1, a.shape[1]):
        peak = torch.maximum(peak, a[:, j])
    return peak


@dataclass(frozen=True)
class FieldSpec:
    """Declaration of one per-Gaussian field.

    Attributes:
        shape: trailing shape of one row (``()`` for a scalar per Gaussian, ``(3,)`` for xyz).
        dtype: element type.
        lr: Adam learning rate; ``None`` makes the field a non-trainable buffer.
    """

    shape: tuple[int, ...] = ()
    dtype: torch.dtype = torch.float32
    lr: float | None = None

    @property
    def trainable(self) -> bool:
        """Whether the field is optimised."""
        return self.lr is not None


class GaussianStore:
    """Per-Gaussian tensors with an Adam optimiser that survives adding and removing rows.

    Args:
        fields: field name -> :class:`FieldSpec`; trainable fields must be floating point.
        device: where the tensors live.
        eps: Adam epsilon (SplaTAM/SGS-SLAM use 1e-15).
        betas: Adam betas.
        fused: use torch's fused Adam kernel where the device supports it.

    Example::

        store = GaussianStore({"means": FieldSpec((3,), lr=1e-4), "birth": FieldSpec((), torch.int64)})
        store.add({"means": torch.zeros(10, 3), "birth": torch.zeros(10, dtype=torch.int64)})
        loss = store["means"].square().sum(); loss.backward(); store.step(); store.zero_grad()
        store.remove(store["means"][:, 0] > 1.0)
    """

    def __init__(
        self,
        fields: Mapping[str, FieldSpec],
        device: torch.device | str = "cpu",
        eps: float = 1e-15,
        betas: tuple[float, float] = (0.9, 0.999),
        fused: bool | None = None,
    ) -> None:
        if not fields:
            raise ValidationError("fields", "{}", "at least one field")
        self.specs: dict[str, FieldSpec] = dict(fields)
        self.device = torch.device(device)
        for name, spec in self.specs.items():
            if spec.trainable and not spec.dtype.is_floating_point:
                raise ValidationError(
                    f"fields.{name}.dtype", spec.dtype, "a floating dtype for a trainable field"
                )
            if spec.trainable and not spec.lr >= 0.0:
                raise ValidationError(f"fields.{name}.lr", spec.lr, "a learning rate >= 0")
        self._eps = eps
        self._betas = betas
        self._fused = fused
        self._evidence_steps: set[str] = set()
        self._tensors: dict[str, Tensor] = {name: self._empty(spec) for name, spec in self.specs.items()}
        self.optimizer = self._new_optimizer()

    # ------------------------------------------------------------------------------ queries
    def _empty(self, spec: FieldSpec) -> Tensor:
        t = torch.zeros((0, *spec.shape), dtype=spec.dtype, device=self.device)
        return torch.nn.Parameter(t) if spec.trainable else t

    def __len__(self) -> int:
        return int(next(iter(self._tensors.values())).shape[0])

    @property
    def num_gaussians(self) -> int:
        """N, the number of rows."""
        return len(self)

    def __getitem__(self, name: str) -> Tensor:
        """The [N, ...] tensor of field ``name`` (an ``nn.Parameter`` for trainable fields)."""
        try:
            return self._tensors[name]
        except KeyError:
            raise KeyError(f"no field {name!r}; fields: {', '.join(self.specs)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._tensors

    def __iter__(self) -> Iterator[str]:
        return iter(self._tensors)

    @property
    def parameter_names(self) -> list[str]:
        """Names of the trainable fields, in declaration order."""
        return [n for n, s in self.specs.items() if s.trainable]

    @property
    def buffer_names(self) -> list[str]:
        """Names of the non-trainable fields, in declaration order."""
        return [n for n, s in self.specs.items() if not s.trainable]

    def lr(self, name: str) -> float:
        """Current learning rate of the trainable field ``name``."""
        return float(self._group(name)["lr"])

    def set_lr(self, name: str, lr: float) -> None:
        """Change the learning rate of the trainable field ``name``."""
        if not lr >= 0.0:
            raise ValidationError(f"lr.{name}", lr, "a learning rate >= 0")
        self._group(name)["lr"] = float(lr)

    # ------------------------------------------------------------------------------ optimiser
    def _new_optimizer(self, lrs: Mapping[str, float] | None = None) -> torch.optim.Adam:
        groups = [
            {"params": [self._tensors[n]], "lr": (lrs or {}).get(n, self.specs[n].lr), "name": n}
            for n in self.parameter_names
        ]
        fused = self._fused
        if fused is None:
            fused = self.device.type in ("cpu", "cuda")
        return torch.optim.Adam(groups, lr=0.0, betas=self._betas, eps=self._eps, fused=fused)

    def _group(self, name: str) -> dict[str, Any]:
        for group in self.optimizer.param_groups:
            if group["name"] == name:
                return group
        raise KeyError(f"{name!r} is not a trainable field; trainable: {', '.join(self.parameter_names)}")

    def reset_optimizer(self) -> None:
        """Forget all Adam moments and step counts (learning rates are kept)."""
        lrs = {n: self.lr(n) for n in self.parameter_names}
        self.optimizer = self._new_optimizer(lrs)

    def zero_grad(self) -> None:
        """Drop the gradients of every trainable field."""
        self.optimizer.zero_grad(set_to_none=True)

    def set_evidence_steps(self, name: str, enabled: bool = True) -> None:
        """Make the steps of trainable field ``name`` grow with the evidence each row receives.

        Adam divides each element's step by its own gradient RMS, so a Gaussian that only ever
        receives weak gradients (low-confidence labels, a faint blending weight) moves as fast as
        a well-supervised one, and any per-pixel loss weighting is normalised away. With evidence
        steps, the field's Adam epsilon is set before every step to the RMS of the field's
        non-zero gradient rows: a row whose gradient is well below that RMS moves in proportion to
        its gradient (as with SGD), one at or above it takes about half an Adam step.
        """
        self._group(name)
        if enabled:
            self._evidence_steps.add(name)
        else:
            self._evidence_steps.discard(name)

    def step(self) -> None:
        """One Adam step over every trainable field that has a gradient."""
        for name in self._evidence_steps:
            self._group(name)["eps"] = self._evidence_eps(name)
        self.optimizer.step()

    def _evidence_eps(self, name: str) -> float:
        grad = self._tensors[name].grad
        if grad is None or grad.numel() == 0:
            return self._eps
        g = grad.detach().reshape(len(grad), -1)
        active = _row_peak(g.abs()) > 0
        if not bool(active.any()):
            return self._eps
        rows = g.index_select(0, torch.nonzero(active).squeeze(1))  # g[active], faster
        return max(float(rows.square().mean().sqrt()), self._eps)

    def nbytes(self) -> dict[str, int]:
        """Bytes held by the field values and by the Adam state."""
        fields = sum(t.numel() * t.element_size() for t in self._tensors.values())
        adam = sum(
            v.numel() * v.element_size()
            for state in self.optimizer.state.values()
            for v in state.values()
            if torch.is_tensor(v)
        )
        return {"fields": fields, "adam": adam}

    def gradients_finite(self) -> bool:
        """Whether every existing gradient is finite (no NaN, no inf)."""
        grads = [p.grad for p in (self._tensors[n] for n in self.parameter_names) if p.grad is not None]
        return all_finite(*grads)

    def nonfinite_fields(self) -> list[str]:
        """Names of floating fields that hold NaN or inf values."""
        return [n for n, t in self._tensors.items() if t.is_floating_point() and not all_finite(t)]

    def _swap(self, name: str, new_value: Tensor, transform_state) -> None:
        """Replace field ``name`` by ``new_value``, mapping its Adam state with ``transform_state``."""
        if not self.specs[name].trainable:
            self._tensors[name] = new_value
            return
        old = self._tensors[name]
        new = torch.nn.Parameter(new_value.contiguous())
        group = self._group(name)
        group["params"][0] = new
        state = self.optimizer.state.pop(old, None)
        if state:
            self.optimizer.state[new] = {
                k: transform_state(v) if torch.is_tensor(v) and v.shape == old.shape else v
                for k, v in state.items()
            }
        self._tensors[name] = new

    # ------------------------------------------------------------------------------ rows
    def add(self, rows: Mapping[str, Tensor]) -> Tensor:
        """Append Gaussians; every field must be given, as [M, *shape] tensors.

        Values are converted to the field's dtype and device. New rows get zero Adam moments.

        Returns:
            [M] int64 indices of the new rows.

        Raises:
            ValidationError: naming the field when one is missing, unknown, or has the wrong
                shape or a different row count from the others; or holds non-finite values.
        """
        missing = [n for n in self.specs if n not in rows]
        unknown = [n for n in rows if n not in self.specs]
        if missing or unknown:
            raise ValidationError(
                "rows", f"missing {missing}, unknown {unknown}", f"exactly the fields {list(self.specs)}"
            )
        counts = {int(v.shape[0]) if v.ndim else -1 for v in rows.values()}
        if len(counts) != 1 or -1 in counts:
            raise ValidationError(
                "rows", f"row counts {sorted(counts)}", "the same number of rows in every field"
            )
        m = counts.pop()
        converted: dict[str, Tensor] = {}
        for name, spec in self.specs.items():
            value = rows[name].to(device=self.device, dtype=spec.dtype)
            if tuple(value.shape[1:]) != spec.shape:
                raise ValidationError(
                    f"rows.{name}", f"shape {tuple(value.shape)}", f"[{m}, {list(spec.shape)}]"
                )
            if not all_finite(value):
                raise ValidationError(f"rows.{name}", "non-finite values", "finite values")
            converted[name] = value
        start = len(self)
        if m == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        for name, value in converted.items():
            old = self._tensors[name]
            joined = torch.cat([old.detach(), value])
            self._swap(name, joined, lambda s, m=m: torch.cat([s, s.new_zeros((m, *s.shape[1:]))]))
        return torch.arange(start, start + m, device=self.device)

    def remove(self, mask: Tensor) -> int:
        """Remove the rows where ``mask`` [N] (bool) is True; their Adam moments go with them.

        Returns:
            The number of rows removed (nothing is rebuilt when it is 0).
        """
        n = len(self)
        if mask.dtype != torch.bool or tuple(mask.shape) != (n,):
            raise ValidationError(
                "mask", f"{mask.dtype} {tuple(mask.shape)}", f"a bool tensor of shape [{n}]"
            )
        mask = mask.to(self.device)
        removed = int(mask.sum())
        if removed == 0:
            return 0
        keep = ~mask
        for name in self.specs:
            self._swap(name, self._tensors[name].detach()[keep], lambda s: s[keep])
        return removed

    def set_values(self, name: str, values: Tensor, reset_moments: bool = True) -> None:
        """Overwrite every row of field ``name`` (e.g. an opacity reset).

        Args:
            name: the field.
            values: [N, *shape] new values.
            reset_moments: zero the Adam moments of the field (they describe the old values).
        """
        spec = self.specs[name]
        values = values.to(device=self.device, dtype=spec.dtype)
        if tuple(values.shape) != (len(self), *spec.shape):
            raise ValidationError(
                f"values.{name}", f"shape {tuple(values.shape)}", f"[{len(self)}, {list(spec.shape)}]"
            )
        self._swap(name, values.clone(), torch.zeros_like if reset_moments else (lambda s: s))

    # ------------------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Field values, Adam state and learning rates, as CPU tensors and plain values."""
        adam: dict[str, dict[str, Any]] = {}
        for name in self.parameter_names:
            state = self.optimizer.state.get(self._tensors[name], {})
            adam[name] = {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in state.items()}
        return {
            "fields": {n: t.detach().cpu().clone() for n, t in self._tensors.items()},
            "adam": adam,
            "lrs": {n: self.lr(n) for n in self.parameter_names},
        }

    def snapshot(self) -> dict[str, Any]:
        """Copies of the field values, the Adam state and the optimiser's group settings, kept on
        the store's device (cheap to take every frame; see :meth:`restore`)."""
        adam = {}
        for name in self.parameter_names:
            state = self.optimizer.state.get(self._tensors[name], {})
            adam[name] = {k: v.detach().clone() if torch.is_tensor(v) else v for k, v in state.items()}
        return {
            "fields": {n: t.detach().clone() for n, t in self._tensors.items()},
            "adam": adam,
            "groups": [{k: v for k, v in g.items() if k != "params"} for g in self.optimizer.param_groups],
        }

    def restore(self, snapshot: Mapping[str, Any]) -> None:
        """Put the store back bit for bit as :meth:`snapshot` saw it (the snapshot stays usable)."""
        self._tensors = {
            n: torch.nn.Parameter(t.clone()) if self.specs[n].trainable else t.clone()
            for n, t in snapshot["fields"].items()
        }
        self.optimizer = self._new_optimizer()
        for group, saved in zip(self.optimizer.param_groups, snapshot["groups"], strict=True):
            group.update(saved)
        for name, saved in snapshot["adam"].items():
            if saved:
                self.optimizer.state[self._tensors[name]] = {
                    k: v.clone() if torch.is_tensor(v) else v for k, v in saved.items()
                }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore fields, Adam state and learning rates saved by :meth:`state_dict`.

        Raises:
            ValidationError: when the saved fields do not match this store's declaration.
        """
        fields = state["fields"]
        if set(fields) != set(self.specs):
            raise ValidationError("state.fields", sorted(fields), f"the fields {sorted(self.specs)}")
        tensors: dict[str, Tensor] = {}
        for name, spec in self.specs.items():
            value = torch.as_tensor(fields[name]).to(device=self.device, dtype=spec.dtype)
            if tuple(value.shape[1:]) != spec.shape:
                raise ValidationError(
                    f"state.fields.{name}", f"shape {tuple(value.shape)}", f"[N, {list(spec.shape)}]"
                )
            tensors[name] = torch.nn.Parameter(value.clone()) if spec.trainable else value.clone()
        if len({int(t.shape[0]) for t in tensors.values()}) != 1:
            raise ValidationError("state.fields", "different row counts", "the same number of rows")
        self._tensors = tensors
        self.optimizer = self._new_optimizer(state.get("lrs"))
        for name, saved in state.get("adam", {}).items():
            if not saved:
                continue
            param = self._tensors[name]
            self.optimizer.state[param] = {
                k: torch.as_tensor(v).to(param.device).clone() if isinstance(v, (Tensor, np.ndarray)) else v
                for k, v in saved.items()
            }
