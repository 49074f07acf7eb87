"""One Scenario from flat settings: the round trip, the one-line refusals, and every entry point
(run/compare --set, a sweep's spec, the lab's sweep and JSON) taking the same names through it."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

import fjmpc_lab
from fjmpc_lab.engine.controllers import PRESETS
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.realism import REALISM, Realism, make_realism
from fjmpc_lab.engine.scenario import DISTURBANCE_NAMES, DISTURBANCES, GROUPS, NAMES, PENDULUM_NAMES, Scenario
from fjmpc_lab.errors import ParameterError

#: a scenario with a value off its default in every group
SETTINGS = {
    "controller": "sp",
    "K": 1000.0,
    "tau_max": 80.0,
    "gamma_rf": 4.0,
    "Q_y": (2.0, 1e-3),
    "reference": "chirp",
    "amplitude": 0.1,
    "duration": 2.5,
    "dq_max": 6.0,
    "safety": False,
    "disturbance": "impact",
    "t_impact": 0.3,
    "l_p": 0.4,
    "realism": "hardware",
    "plant.K": 900.0,
    "sensor.tau_noise": 0.2,
}


def test_from_settings_builds_each_part_and_settings_gives_them_back_exactly() -> None:
    sc = Scenario.from_settings(SETTINGS)
    assert sc.model == JointParams(K=1000.0, tau_max=80.0)
    assert sc.gains == dataclasses.replace(PRESETS["sp"], gamma_rf=4.0, Q_y=(2.0, 1e-3))
    assert sc.realism == make_realism("hardware", {"plant.K": 900.0, "sensor.tau_noise": 0.2})
    assert sc.plant.K == 900.0 and sc.plant.tau_max == 80.0  # the true plant: the model, plant.* replacing
    assert sc.disturbance == PendulumImpact(t_impact=0.3, l_p=0.4)
    assert (sc.safety.enabled, sc.safety.dq_max, sc.seconds) == (False, 6.0, 2.5)
    assert sc.make_reference().amplitude == 0.1
    flat = sc.settings()
    others = set(DISTURBANCE_NAMES) - set(PENDULUM_NAMES)  # a push's and a wall's: not this scenario's
    assert tuple(flat) == tuple(n for n in NAMES if n != "realism" and n not in others)  # in GROUPS order
    assert Scenario.from_settings(flat) == sc
    assert Scenario.from_settings(flat).settings() == flat
    assert {k: v for k, v in SETTINGS.items() if k != "realism"}.items() <= flat.items()


def test_unset_names_keep_their_defaults_and_the_pendulum_needs_the_impact() -> None:
    assert Scenario.from_settings({}) == Scenario()
    assert Scenario.from_settings({"controller": "mpc-slow"}).gains == PRESETS["mpc-slow"]
    assert Scenario.from_settings({"t_impact": 0.2}).disturbance is None  # as fjmpc-lab run without --disturbance
    assert Scenario().changed() == {}
    ideal = Realism().settings()
    hardware = {k: v for k, v in REALISM["hardware"].items() if v != ideal[k]}  # the entries off the ideal twin's
    assert Scenario.from_settings({"realism": "hardware"}).changed() == hardware


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"plant.k": 300.0}, "parameter 'plant.k' must be a scenario setting (did you mean plant.K?)"),
        ({"gama_rf": 2.0}, "parameter 'gama_rf' must be a scenario setting (did you mean gamma_rf?)"),
        ({"K": -1.0}, "parameter 'K' must be a number in (0, 1e+06] N·m/rad, got -1.0"),
        ({"controller": "pid"}, "parameter 'controller' must be one of motor-pd, sp,"),
        ({"disturbance": "wind"}, "parameter 'disturbance' must be one of none, impact, push, wall, got 'wind'"),
        ({"amplitude": 20.0}, "parameter 'amplitude' must be a number in [-10, 10] rad, got 20.0"),
        ({"N_C": 60}, "parameter 'N_C' must be an integer in [1, N_P=50], got 60"),
        ({"realism": "lab"}, "parameter 'realism' must be one of ideal, hardware, fitted, got 'lab'"),
    ],
)
def test_bad_settings_are_refused_in_one_line_naming_the_parameter(settings: dict, message: str) -> None:
    with pytest.raises(ParameterError) as e:
        Scenario.from_settings(settings)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_every_entry_point_takes_the_scenarios_names() -> None:
    """--set, a sweep spec and the lab sweep's axes are the scenario's names (less those with their own
    flag or spec key): a new field of a scenario class and its registry spec reach every one of them."""
    from fjmpc_lab.app.views.sweep_panel import AXES
    from fjmpc_lab.cli import FLAGS, SETTABLE
    from fjmpc_lab.runs.sweep import SWEEPABLE

    assert SETTABLE == tuple(n for n in NAMES if n not in FLAGS)
    assert set(SWEEPABLE) == set(SETTABLE)
    assert set(AXES) <= set(SWEEPABLE) and not set(AXES) & set(PENDULUM_NAMES)
    assert set(GROUPS["model"]) == {f.name for f in dataclasses.fields(JointParams)}
    assert set(GROUPS["disturbance"][1:]) == {f.name for c in DISTURBANCES.values() for f in dataclasses.fields(c)}


def test_a_sweep_run_and_a_cli_run_are_the_same_scenario() -> None:
    """Every settable name set at once, from --set text and from a sweep's [set]: one Scenario."""
    import argparse

    from fjmpc_lab.cli import SETTABLE, _parse_sets, _scenario
    from fjmpc_lab.runs.sweep import parse_spec, run_settings, scenario

    base = Scenario.from_settings(SETTINGS).settings()
    values = {n: base[n] if base[n] is not None else 0.5 for n in SETTABLE if n in base}  # the impact's fields
    values["sensor.encoder_bits"] = 16  # an int
    text = [f"{n}={','.join(map(repr, v)) if isinstance(v, tuple) else v}" for n, v in values.items()]
    args = argparse.Namespace(disturbance="impact", reference="chirp", duration=2.5, realism="ideal")
    from_cli = _scenario(args, "sp", _parse_sets(text))
    spec = parse_spec(
        {
            "controllers": ["sp"],
            "reference": "chirp",
            "duration": 2.5,
            "disturbance": "impact",
            "set": {n: list(v) if isinstance(v, tuple) else v for n, v in values.items()},
        }
    )
    ((name, sets),) = run_settings(spec, [0])
    from_sweep = scenario(spec, name, sets)
    assert from_cli == from_sweep
    assert {n: from_cli.settings()[n] for n in SETTABLE if n in base} == values


#: the modules that each had their own "flat settings → joint, gains, realism, reference"
CALL_SITES = ("cli.py", "runs/sweep.py", "runs/report.py", "app/views/sweep_panel.py", "session/lab_session.py")
#: what those copies were built from; through Scenario none of them needs these
OLD_PIECES = {"apply_overrides", "make_realism", "JOINT_FIELDS", "GAIN_FIELDS", "SAFETY_SPECS"}


@pytest.mark.parametrize("path", CALL_SITES)
def test_the_call_sites_build_through_scenario(path: str) -> None:
    tree = ast.parse((Path(fjmpc_lab.__file__).parent / path).read_text(encoding="utf-8"))
    imported = {
        (node.module, a.name)
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module
        for a in node.names
    }
    assert any(m == "fjmpc_lab.engine.scenario" for m, _ in imported), path
    old = {n for m, n in imported if m.startswith("fjmpc_lab.engine.") and m != "fjmpc_lab.engine.scenario"}
    assert not old & OLD_PIECES, (path, old & OLD_PIECES)


def test_a_new_model_parameter_is_its_field_and_its_spec_only(tmp_path: Path) -> None:
    """A copy of the package with one more JointParams field and its registry spec, nothing else:
    ``run --set``, a sweep's grid, the Scenario round trip and the lab's JSON all take it."""
    import os
    import shutil
    import subprocess
    import sys

    pkg = tmp_path / "fjmpc_lab"
    shutil.copytree(Path(fjmpc_lab.__file__).parent, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    for path, anchor, added in (
        ("engine/params.py", "    mgl: float = 0.0\n", "    J_load: float = 0.0\n"),
        (
            "engine/specs.py",
            '"Link gravity torque m·g·l", 0.0),\n',
            '    "J_load": _f(0.0, 1e3, "kg·m²", "J", "Load", 0.0),\n',
        ),
    ):
        text = (pkg / path).read_text(encoding="utf-8")
        assert text.count(anchor) == 1, path
        (pkg / path).write_text(text.replace(anchor, anchor + added), encoding="utf-8")
    probe = """
import json
from fjmpc_lab.cli import main
from fjmpc_lab.engine.scenario import Scenario
from fjmpc_lab.runs.sweep import parse_spec, run_settings, scenario
from fjmpc_lab.session.lab_session import LabSession
assert main(["run", "--controller", "sp", "--duration", "0.01", "--set", "J_load=0.3"]) == 0
sc = Scenario.from_settings({"J_load": 0.3})
assert sc.model.J_load == 0.3 and Scenario.from_settings(sc.settings()) == sc
spec = parse_spec({"controllers": ["sp"], "grid": {"J_load": [0.0, 0.5]}})
assert [scenario(spec, n, s).model.J_load for n, s in run_settings(spec, [0, 1])] == [0.0, 0.5]
assert json.loads(LabSession().to_json())["joint"]["J_load"] == 0.0
print("J_load taken")
"""
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("J_load taken")


def test_the_lab_json_builds_one_scenario_per_controller_and_keeps_the_joint_out_of_the_gains() -> None:
    import json

    from fjmpc_lab.session.lab_session import LabSession

    s = LabSession()
    s.set_value("K", 500.0)
    s.set_value("realism", "hardware")
    doc = json.loads(s.to_json())
    t = LabSession()
    t.load_json(json.dumps(doc))
    assert t.scenario == s.scenario and t.to_json() == s.to_json()
    doc["gains"]["sp"]["K"] = 3.0  # a joint name among the gains: refused, not applied to the joint
    with pytest.raises(ParameterError, match=r"^parameter 'gains\.sp\.K' must be a gain, one of omega_n"):
        t.load_json(json.dumps(doc))
    assert t.joint.K == 500.0
