"""Parameter validation: every field checked, with the parameter's name and range in the message."""

import dataclasses
import math

import pytest

from fjmpc_lab.engine.params import PRESETS, SPECS, Gains, JointParams, apply_overrides, parse_value
from fjmpc_lab.errors import ParameterError


def test_defaults_are_the_papers_joint_and_table_i():
    """Paper Sec. IV: B = 0.598 kg·m², K = 362 N·m/rad, M = 1 kg·m², ±100 N·m, 1 kHz; Table I gains."""
    j = JointParams()
    assert (j.M, j.B, j.K, j.tau_max, j.Ts) == (1.0, 0.598, 362.0, 100.0, 1e-3)
    assert (PRESETS["motor-pd"].omega_n, PRESETS["motor-pd"].zeta) == (14.0, 0.7)
    assert (PRESETS["sp"].gamma_rf, PRESETS["sp"].zeta_f, PRESETS["sp"].omega_n) == (2.0, 1.0, 15.0)
    assert PRESETS["mpc-full"].Q_y == (60.0, 2e-2, 5e-4) and PRESETS["mpc-full"].Q_u == (2e-6,)
    assert PRESETS["mpc-slow"].Q_y == (5.0, 1e-2) and PRESETS["mpc-slow"].Q_u == (1e-5,)
    assert PRESETS["mpc-fast"].Q_y == (1.0, 5e-3) and PRESETS["mpc-fast"].Q_u == (1.3,)
    assert all((g.N_P, g.N_C) == (50, 5) for g in PRESETS.values())


@pytest.mark.parametrize("name", ["M", "B", "K", "tau_max", "Ts"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, 1e30, "1", True, None])
def test_joint_fields_refuse_bad_values(name, bad):
    """Non-positive, non-finite, absurd and non-numeric values are refused by name."""
    if name == "Ts" and bad == 0.0:
        bad = 0.5
    with pytest.raises(ParameterError, match=f"'{name}'"):
        JointParams(**{name: bad})


@pytest.mark.parametrize(
    "change,name",
    [
        ({"N_C": 0}, "N_C"),
        ({"N_C": 51}, "N_C"),
        ({"N_P": 0}, "N_P"),
        ({"N_P": 10**9}, "N_P"),
        ({"Q_y": (1.0, -1.0)}, "Q_y"),
        ({"Q_u": (0.0,)}, "Q_u"),
        ({"Q_y": ()}, "Q_y"),
        ({"omega_n": -1}, "omega_n"),
        ({"zeta": math.nan}, "zeta"),
        ({"gamma_rf": 1e6}, "gamma_rf"),
        ({"solver": "gurobi"}, "solver"),
        ({"terminal_cost": "yes"}, "terminal_cost"),
        ({"slow_inertia": "heavy"}, "slow_inertia"),
        ({"N_P": 2.5}, "N_P"),
    ],
)
def test_gain_fields_refuse_bad_values(change, name):
    """Each gain is checked against its range; N_C is checked against N_P."""
    with pytest.raises(ParameterError, match=f"'{name}'"):
        dataclasses.replace(PRESETS["mpc-fast"], **change)


def test_messages_are_one_line_with_the_range():
    """The error names the parameter, its range and unit, and the value received."""
    with pytest.raises(ParameterError) as e:
        JointParams(K=-5.0)
    assert str(e.value) == "parameter 'K' must be a number in (0, 1e+06] N·m/rad, got -5.0"
    assert "\n" not in str(e.value)


def test_parse_and_override():
    """--set text becomes typed values; overrides return validated copies."""
    assert parse_value("Q_y", "60, 2e-2,5e-4") == (60.0, 0.02, 5e-4)
    assert parse_value("N_P", "30") == 30 and parse_value("terminal_cost", "off") is False
    with pytest.raises(ParameterError, match="'N_P'"):
        parse_value("N_P", "3.5")
    j, g = apply_overrides(JointParams(), Gains(), {"K": 1000.0, "N_P": 20})
    assert j.K == 1000.0 and g.N_P == 20
    with pytest.raises(ParameterError):
        apply_overrides(JointParams(), Gains(), {"bogus": 1})
    assert set(SPECS) >= {f.name for f in dataclasses.fields(JointParams)}
