"""``hexfault up --diagnosis``: fault-state parameters for every stage 1, checked before
anything starts (a bad name, value or range is a clear error, not a child that dies)."""

from __future__ import annotations

import argparse

import pytest

from hexfault.cli.up import build_parser, config_from_args, rough_ground_hint
from hexfault.errors import ConfigError


def _config(*argv: str):
    parser = build_parser(argparse.ArgumentParser())
    return config_from_args(parser.parse_args(list(argv)), parser)


def test_diagnosis_parameters_reach_the_config():
    assert _config().diagnosis == []
    cfg = _config("--diagnosis", "change_weight=4", "--diagnosis", "declare_p=0.995",
                  "--diagnosis", "declare_hold_s=0.5", "--diagnosis", "unsteady_hold_s=1")
    assert cfg.diagnosis == ["change_weight=4", "declare_p=0.995", "declare_hold_s=0.5",
                             "unsteady_hold_s=1"]


@pytest.mark.parametrize("bad, match", [
    ("change_weight", "NAME=NUMBER"),
    ("nonsense=1", "unknown diagnosis parameter"),
    ("change_weight=-1", "change_weight must be >= 0"),
    ("declare_p=2", "declare_p must be in"),
    ("declare_hold_s=-0.5", "declare_hold_s must be >= 0"),
    ("unsteady_hold_s=-1", "unsteady_hold_s must be >= 0"),
])
def test_bad_diagnosis_parameters_are_refused_before_start(bad, match):
    with pytest.raises(ConfigError, match=match):
        _config("--diagnosis", bad)


def test_terrain_reaches_the_config_and_the_robots_runs():
    from hexfault.simulator.cli import config_from_args as sim_config
    from hexfault.simulator.cli import register

    assert _config().terrain == "flat"
    assert _config("--terrain", "rough").terrain == "rough"
    with pytest.raises(SystemExit):
        _config("--terrain", "lava")
    # What each robot of `hexfault up --terrain rough` runs: `hexfault sim --terrain rough`,
    # the endless height field (a live run has no set end); flat ground stays flat.
    top = argparse.ArgumentParser()
    register(top.add_subparsers())
    rough = sim_config(top.parse_args(["sim", "--terrain", "rough"])).live.run
    assert rough.terrain == "rough" and rough.endless
    flat = sim_config(top.parse_args(["sim"])).live.run
    assert flat.terrain == "flat" and not flat.endless


def test_rough_ground_without_the_hold_gets_a_hint():
    assert rough_ground_hint(_config()) is None
    assert rough_ground_hint(_config("--terrain", "rough", "--diagnosis",
                                     "unsteady_hold_s=0.5")) is None
    hint = rough_ground_hint(_config("--terrain", "rough", "--diagnosis", "change_weight=4"))
    assert hint is not None and "--diagnosis unsteady_hold_s=0.5" in hint
    # An explicit 0, or a later 0 overriding a hold, is no hold.
    assert rough_ground_hint(_config("--terrain", "rough", "--diagnosis", "unsteady_hold_s=0"))
    assert rough_ground_hint(_config("--terrain", "rough", "--diagnosis", "unsteady_hold_s=1",
                                     "--diagnosis", "unsteady_hold_s=0"))
