"""Picking a compiled backend or its Python reference: the reference when asked for, or when the
compiled one cannot be had, with one warning per kind of fallback."""

from __future__ import annotations

import logging

import pytest

from octosplat.core import native


class Native:
    pass


class Reference:
    pass


def broken() -> Native:
    raise RuntimeError("building the k kernel failed: no compiler")


@pytest.fixture(autouse=True)
def fresh(monkeypatch):
    monkeypatch.setattr(native, "_FELL_BACK", set())


def test_the_reference_is_built_when_asked_for_and_the_native_backend_is_not():
    assert isinstance(native.native_or_reference("reference", broken, Reference, "k unavailable"), Reference)
    assert isinstance(native.native_or_reference("native", Native, Reference, "k unavailable"), Native)


def test_a_native_backend_that_cannot_be_built_falls_back_with_one_warning(caplog):
    logger = logging.getLogger("octosplat.test_fallback")
    with caplog.at_level(logging.WARNING, logger=logger.name):
        for _ in range(3):
            picked = native.native_or_reference("native", broken, Reference, "k unavailable", logger)
            assert isinstance(picked, Reference)
        native.native_or_reference("native", broken, Reference, "j unavailable", logger)
    messages = [(r.name, r.getMessage()) for r in caplog.records]
    assert messages == [
        (logger.name, "k unavailable: building the k kernel failed: no compiler"),
        (logger.name, "j unavailable: building the k kernel failed: no compiler"),
    ]


def test_errors_other_than_a_failed_build_are_not_hidden():
    def wrong() -> Native:
        raise ValueError("threads must be >= 0")

    with pytest.raises(ValueError, match="threads"):
        native.native_or_reference("native", wrong, Reference, "k unavailable")
