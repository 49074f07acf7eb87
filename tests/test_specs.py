"""The parameter registry: one spec per parameter, the lab's ranges inside the engine's."""

from __future__ import annotations

import dataclasses
import math

import pytest

from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.specs import SPECS, check, parse_value
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.session.controls import CONTROLS, check_value


@pytest.mark.parametrize("name", [n for n, s in SPECS.items() if s.slider])
def test_every_lab_slider_lies_inside_the_engines_range(name: str) -> None:
    """A slider's ends and its default are values the engine accepts; its step divides nothing below zero."""
    spec = SPECS[name]
    lo, hi, step = spec.slider
    assert lo < hi and step > 0
    assert check(name, lo) == lo and check(name, hi) == hi  # the engine accepts both ends
    assert spec.lo <= lo and hi <= spec.hi and not (spec.lo_open and lo == spec.lo)


def test_every_field_and_control_has_one_spec() -> None:
    """Joint and gain fields, and every lab control, are registry entries with their defaults."""
    for cls in (JointParams, Gains):
        for f in dataclasses.fields(cls):
            assert f.name in SPECS
            if not isinstance(f.default, tuple) or f.name not in ("Q_y", "Q_u"):
                assert SPECS[f.name].default == f.default, f.name
    assert set(CONTROLS) <= set(SPECS)
    assert all(CONTROLS[n].label.startswith(SPECS[n].label) for n in CONTROLS)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("N_P", 40.5),
        ("N_P", "40"),
        ("terminal_cost", "false"),
        ("terminal_cost", 0),
        ("terminal_cost", None),
        ("K", math.nan),
        ("K", True),
        ("Q_y", [1.0] * 9),
        ("Q_y", "1, x"),
        ("slow_inertia", "heavy"),
    ],
)
def test_one_rule_refuses_the_same_values_everywhere(name: str, value: object) -> None:
    """The engine and the lab refuse what viser's casts would have turned into something else."""
    with pytest.raises(ParameterError, match=f"'{name}'"):
        check(name, value)
    if name in CONTROLS:
        with pytest.raises(ParameterError, match=f"'{name}'"):
            check_value(name, value)


def test_the_lab_checks_its_slider_range_and_the_cli_the_engines() -> None:
    """K = 5000 is a valid joint but beyond the lab's slider (3000)."""
    assert check("K", 5000.0) == 5000.0
    with pytest.raises(ParameterError, match=r"\[10, 3000\]"):
        check_value("K", 5000.0)
    assert parse_value("safety", "off") is False and parse_value("terminal_cost", "YES") is True
    with pytest.raises(ParameterError, match="'safety'"):
        parse_value("safety", "maybe")
