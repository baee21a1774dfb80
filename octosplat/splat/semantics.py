"""Semantic colour encoding of the SGS-style backbones: class colours, neutral value, probabilities.

Maps class ids to the 3-channel "semantic colour" the Gaussians carry and back to class
probabilities; :class:`ColorSemantics` gives the colour backbones their contract's semantic methods
from it. It knows nothing about rendering.

The encoding follows the paper authors' SGS-SLAM-derived code:

====================  ==================
class                 colour (R, G, B)
====================  ==================
background (0)        (0, 0, 0)
fruit (1)             (1, 0, 0)
leaf (2)              (0, 1, 0)
neutral (no class)    (0.5, 0.5, 0.5)
====================  ==================

Black background matters: an image region no Gaussian covers renders black, i.e. background.

Class probabilities from a colour ``s`` (clamped to [0, 1]) are a softmax over the classes of the
negative squared distance to each class colour, normalised by the diameter of the colour cube::

    d_c = |s - e_c|^2 / 3            p_c = exp(-d_c / T) / sum_k exp(-d_k / T),  T = 0.1

The neutral colour is equidistant (d = 0.25) from all three class colours, so it maps to the
uniform distribution: a Gaussian that has never been supervised carries no class information.
A pure class colour gives its class p = 0.93 (background) to 0.96 (fruit, leaf). The
likeliest class is the nearest colour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.core.types import NUM_CLASSES, SemanticClass

UNLABELLED = -1
"""Label of a pixel that has no semantic prediction (a frame without segmentation)."""


def _default_colors() -> tuple[tuple[float, float, float], ...]:
    table = {
        SemanticClass.BACKGROUND: (0.0, 0.0, 0.0),
        SemanticClass.FRUIT: (1.0, 0.0, 0.0),
        SemanticClass.LEAF: (0.0, 1.0, 0.0),
    }
    return tuple(table[SemanticClass(c)] for c in range(NUM_CLASSES))


@dataclass(frozen=True)
class SemanticColorEncoding:
    """Class colours of the 3-channel semantic encoding and the rules derived from them.

    Attributes:
        colors: per class id, its RGB semantic colour in [0, 1].
        neutral: the colour of a Gaussian without class information.
        temperature: softmax temperature T of :meth:`probabilities` (in normalised squared
            distance units).
    """

    colors: tuple[tuple[float, float, float], ...] = field(default_factory=_default_colors)
    neutral: tuple[float, float, float] = (0.5, 0.5, 0.5)
    temperature: float = 0.1

    @property
    def num_classes(self) -> int:
        """C, the number of classes."""
        return len(self.colors)

    @property
    def channels(self) -> int:
        """S, the number of semantic channels (3)."""
        return 3

    def color_table(self, device: torch.device | str | None = None) -> Tensor:
        """[C, 3] float32 class colours."""
        return torch.tensor(self.colors, dtype=torch.float32, device=device)

    def encode(self, labels: Tensor) -> Tensor:
        """Semantic colours [..., 3] of class ids ``labels`` [...] (int64).

        Unlabelled entries (:data:`UNLABELLED`) get the neutral colour.

        Raises:
            ValidationError: for a label outside ``[-1, C - 1]``.
        """
        if labels.numel() and (int(labels.min()) < UNLABELLED or int(labels.max()) >= self.num_classes):
            raise ValidationError(
                "labels",
                f"values in [{int(labels.min())}, {int(labels.max())}]",
                f"class ids in [0, {self.num_classes - 1}] or {UNLABELLED}",
            )
        table = torch.cat(
            [self.color_table(labels.device), torch.tensor([self.neutral], device=labels.device)]
        )
        index = torch.where(labels < 0, torch.full_like(labels, self.num_classes), labels)
        return table[index]

    def neutral_colors(self, n: int, device: torch.device | str | None = None) -> Tensor:
        """[n, 3] float32 neutral colours."""
        return torch.tensor(self.neutral, dtype=torch.float32, device=device).expand(n, 3).clone()

    def squared_distances(self, colors: Tensor) -> Tensor:
        """[..., C] squared distance of ``colors`` [..., 3] (clamped to [0, 1]) to every class
        colour, divided by 3 so that it lies in [0, 1]."""
        s = colors.clamp(0.0, 1.0)
        table = self.color_table(colors.device).to(colors.dtype)
        return ((s.unsqueeze(-2) - table) ** 2).sum(-1) / 3.0

    def probabilities(self, colors: Tensor) -> Tensor:
        """[..., C] class probabilities of semantic colours [..., 3] (see the module docstring)."""
        return torch.softmax(-self.squared_distances(colors) / self.temperature, dim=-1)

    def distance(self, colors: Tensor, label: int) -> Tensor:
        """[...] L2 distance of ``colors`` [..., 3] (clamped to [0, 1]) to the colour of class
        ``label``, divided by sqrt(3) so that it lies in [0, 1] (the background-pruning rule)."""
        if not 0 <= label < self.num_classes:
            raise ValidationError("label", label, f"a class id in [0, {self.num_classes - 1}]")
        target = torch.tensor(self.colors[label], dtype=colors.dtype, device=colors.device)
        return (colors.clamp(0.0, 1.0) - target).norm(dim=-1) / math.sqrt(3.0)


DEFAULT_ENCODING = SemanticColorEncoding()
"""The encoding of the paper authors' code (background black, fruit red, leaf green)."""


class ColorSemantics:
    """The semantic methods of the backbone contract for a backbone whose ``semantics`` store field
    [N, 3] holds semantic colours in :attr:`encoding` (SGS, surfel2d), written once.

    Put it before :class:`~octosplat.splat.backbone.GaussianBackbone` in the bases; it reads the
    backbone's ``store`` and ``device``.
    """

    encoding: SemanticColorEncoding = DEFAULT_ENCODING

    def semantic_target(self, targets) -> Tensor:  # noqa: ANN001 - MappingTargets
        """[H, W, 3] the keyframe's labels as semantic colours."""
        return self.encoding.encode(targets.labels)

    def semantic_probs(self) -> Tensor:
        """[N, C] class probabilities of the Gaussians' semantic colours."""
        return self.encoding.probabilities(self.store["semantics"].detach())

    def rendered_semantic_probs(self, semantics: Tensor) -> Tensor:
        """[H, W, C] class probabilities of a rendered semantic-colour image [H, W, 3]."""
        return self.encoding.probabilities(semantics)

    def neutral_semantics(self, n: int) -> Tensor:
        """[n, 3] neutral colours (uniform class probabilities)."""
        return self.encoding.neutral_colors(n, self.device)

    def color_distance(self, label: int) -> Tensor:
        """[N] L2 distance of the (clamped) semantic colour to the colour of ``label`` over
        sqrt(3): the paper authors' background-pruning rule, in their colour space
        (``background_pruning.distance: semantic_color``). The contract's
        ``semantic_distance`` is defined on probabilities instead."""
        return self.encoding.distance(self.store["semantics"].detach(), label)
