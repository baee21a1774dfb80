"""Exceptions OctoSplat raises for bad input; each names the field, the value and what was expected."""

from __future__ import annotations

from typing import Any


class OctoSplatError(Exception):
    """Base class of every error OctoSplat raises on purpose."""


class ValidationError(OctoSplatError, ValueError):
    """A value failed a check.

    Attributes:
        field: dotted path of the offending field (``frame.depth``, ``camera.width``).
        value: a short description of the value that was given.
        expected: what would have been accepted.
    """

    def __init__(self, field: str, value: Any, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field}: got {_short(value)}, expected {expected}")


class FrameError(ValidationError):
    """A :class:`~octosplat.core.types.Frame` was built from malformed data."""


class ConfigError(OctoSplatError):
    """A pipeline configuration is invalid; ``messages`` holds one line per problem."""

    def __init__(self, messages: list[str]) -> None:
        self.messages = messages
        super().__init__("\n".join(messages))


class PluginError(OctoSplatError):
    """A plugin could not be loaded or registered something invalid."""


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
