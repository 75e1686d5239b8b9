"""Argument types shared by the ``hexfault`` subcommands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def from_parser(parse: Callable[[str], T | None], hint: str) -> Callable[[str], T]:
    """An argparse ``type=`` from a parser that raises ``ValueError`` or gives None (empty):
    the ``ValueError``'s text becomes argparse's error, None becomes ``hint``."""

    def convert(text: str) -> T:
        try:
            value = parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if value is None:
            raise argparse.ArgumentTypeError(hint)
        return value

    return convert


def positive_int(text: str) -> int:
    """An integer >= 1 (counts: trees, rows, runs, calls); argparse reports the error."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def non_negative_int(text: str) -> int:
    """An integer >= 0 (e.g. feedback rounds, where 0 disables feedback)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _number(text: str, what: str = "a number") -> float:
    """``float(text)``, or argparse's "not <what>" error."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    v = _number(text)
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def positive_seconds(text: str) -> float:
    """A time in seconds: a finite number > 0."""
    v = _number(text, "a number of seconds")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a time > 0 s, not {text}")
    return v


def positive_or_off(text: str) -> float | None:
    """A finite number > 0, or ``off`` (None: the feature it sets is switched off)."""
    if text.strip().lower() == "off":
        return None
    v = _number(text, "a number or 'off'")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0 or 'off', got {text}")
    return v


def open_unit_float(text: str) -> float:
    """A number strictly between 0 and 1 (a share)."""
    v = _number(text)
    if not 0.0 < v < 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return v


def unit_float(text: str) -> float:
    """A number in [0, 1] (a weight; 0 and 1 allowed)."""
    v = _number(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v
