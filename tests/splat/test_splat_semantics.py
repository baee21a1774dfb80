"""The semantic colour encoding: class colours, neutral value, probabilities, distances."""

from __future__ import annotations

import math

import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.core.types import SemanticClass
from octosplat.splat.semantics import DEFAULT_ENCODING as ENC


def test_class_colours_follow_the_authors_encoding() -> None:
    labels = torch.tensor([SemanticClass.BACKGROUND, SemanticClass.FRUIT, SemanticClass.LEAF, -1])
    expected = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0.5]])
    assert torch.equal(ENC.encode(labels), expected)
    with pytest.raises(ValidationError, match="labels"):
        ENC.encode(torch.tensor([3]))


def test_neutral_colour_carries_no_class_information() -> None:
    probs = ENC.probabilities(ENC.neutral_colors(4))
    assert torch.allclose(probs, torch.full((4, 3), 1 / 3))


def test_class_colours_map_to_their_class() -> None:
    probs = ENC.probabilities(ENC.color_table())
    assert torch.equal(probs.argmax(1), torch.arange(3))
    assert torch.all(probs.diagonal() > 0.9)
    assert torch.allclose(probs.sum(1), torch.ones(3))


def test_probabilities_clamp_out_of_range_colours() -> None:
    assert torch.allclose(
        ENC.probabilities(torch.tensor([[2.0, -1.0, 0.0]])), ENC.probabilities(torch.tensor([[1.0, 0, 0]]))
    )


def test_background_distance_is_normalised_by_sqrt3() -> None:
    colours = torch.tensor([[0.0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [0.2, 0, 0]])
    d = ENC.distance(colours, int(SemanticClass.BACKGROUND))
    assert torch.allclose(d, torch.tensor([0.0, 1.0, 0.5, 0.2 / math.sqrt(3)]))
    with pytest.raises(ValidationError, match="label"):
        ENC.distance(colours, 5)
