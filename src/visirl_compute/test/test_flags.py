"""Config dataclasses -> CLI flags: one per field, typed from the default (or the annotation when empty)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from visirl_compute.flags import add_config_flags, config_from_args


@dataclass(frozen=True)
class Example:
    rate: float = 0.5
    """A float."""
    steps: int = 3
    """An int."""
    fast: bool = False
    """A switch."""
    xy: tuple[float, float] = (0.5, 0.0)
    """A fixed-length vector."""
    names: tuple[str, ...] = ("a",)
    """Strings."""
    extra: tuple[str, ...] = ()
    """Strings, none by default."""


def _parse(*argv: str) -> Example:
    p = argparse.ArgumentParser()
    add_config_flags(p, Example)
    return config_from_args(p.parse_args(list(argv)), Example)


def test_flags_map_onto_the_fields_with_their_types():
    assert _parse() == Example()
    cfg = _parse("--rate", "2", "--steps", "7", "--fast", "--xy", "1", "2", "--names", "b", "c",
                 "--extra", "camera_fov_deg=15", "camera_eye=[1,2,3]")
    assert cfg == Example(2.0, 7, True, (1.0, 2.0), ("b", "c"), ("camera_fov_deg=15", "camera_eye=[1,2,3]"))
    with pytest.raises(SystemExit):
        _parse("--xy", "1")  # a fixed-length vector takes exactly its length
