"""The semantic sensor model: prior, increments and read-outs, against closed-form values."""

import numpy as np
import pytest

from octosplat.occupancy import SemanticVoxelConfig
from octosplat.occupancy.sensor_model import (
    categorical,
    entropy,
    logit,
    occupancy_logodds,
    occupancy_probability,
)


def test_defaults_are_the_reference_values():
    cfg = SemanticVoxelConfig()
    assert (cfg.resolution, cfg.max_range, cfg.psi, cfg.phi) == (0.05, 1.0, 1.0, -0.1)
    m = cfg.sensor_model()
    assert m.l_max == pytest.approx(9.2102, abs=1e-3)
    assert m.l_min == pytest.approx(-9.2102, abs=1e-3)
    assert m.occupancy_threshold == pytest.approx(0.0)


def test_prior_is_half_occupied_with_uniform_classes():
    m = SemanticVoxelConfig().sensor_model()
    h = np.full(3, m.prior)
    assert occupancy_probability(h) == pytest.approx(0.5)
    np.testing.assert_allclose(categorical(h), [0.5, 1 / 6, 1 / 6, 1 / 6])


def test_unlabelled_hit_matches_the_first_labelled_hit_in_occupancy():
    m = SemanticVoxelConfig().sensor_model()
    labelled = occupancy_logodds(m.prior + m.hit_increment(1))
    unlabelled = occupancy_logodds(m.prior + m.hit_increment(None))
    assert unlabelled == pytest.approx(labelled)
    assert unlabelled == pytest.approx(np.log((np.e + 2 * np.exp(-0.1)) / 3))
    # an unlabelled hit leaves the class distribution given occupancy uniform
    p = categorical(m.prior + m.hit_increment(None))[1:]
    np.testing.assert_allclose(p / p.sum(), [1 / 3] * 3)


def test_free_pass_moves_occupancy_by_phi_exactly():
    m = SemanticVoxelConfig().sensor_model()
    h = np.full(3, m.prior)
    for n in range(1, 6):
        h = m.clamp(h + m.phi)
        assert occupancy_logodds(h) == pytest.approx(n * m.phi)


def test_entropy_and_logit():
    assert entropy(np.array([0.25, 0.25, 0.25, 0.25])) == pytest.approx(np.log(4))
    assert entropy(np.array([1.0, 0.0])) == pytest.approx(0.0)
    assert logit(0.5) == pytest.approx(0.0)
    assert logit(0.9999) == pytest.approx(np.log(9999))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"psi": -0.2}, "psi"),
        ({"bounds_min": (0, 0, 0)}, "bounds_max"),
        ({"bounds_min": (0, 0, 0), "bounds_max": (1, -1, 1)}, "bounds_min"),
        ({"growth": "clip"}, "growth"),
        ({"resolution": 0.0}, "resolution"),
        ({"resolutoin": 0.01}, "resolutoin"),
    ],
)
def test_config_rejects_inconsistent_values(kwargs, field):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=field):
        SemanticVoxelConfig(**kwargs)
