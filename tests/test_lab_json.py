"""The lab session's JSON: written from each controller's Scenario, in the file format it always had."""

from __future__ import annotations

import dataclasses
import json

from fjmpc_lab.engine.params import PRESETS
from fjmpc_lab.engine.scenario import Scenario
from fjmpc_lab.session.lab_session import JSON_FORMAT, LabSession


def _session() -> LabSession:
    """A session with a value changed in every part the file holds."""
    s = LabSession()
    for name, value in (
        ("K", 800.0),
        ("tau_max", 80.0),
        ("controller", "sp"),
        ("omega_n", 12.5),
        ("gamma_rf", 3.0),
        ("controller", "mpc-slow"),
        ("N_P", 30),
        ("Q_y", (2.0, 0.01)),
        ("reference", "chirp"),
        ("amplitude", 0.2),
        ("realism", "hardware"),
        ("error.K", -7.0),
        ("sensor.delay", 2),
        ("safety", False),
        ("speed", 0.5),
    ):
        s.set_value(name, value)
    return s


def _plain(obj: object) -> dict:
    """A dataclass as JSON has it (tuples as lists): the format's own writing, independent of Scenario."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(obj).items()}  # type: ignore[call-overload]


def test_the_file_keeps_its_format() -> None:
    s = _session()
    doc = json.loads(s.to_json())
    assert list(doc) == ["format", "controller", "reference", "joint", "gains", "run", "hardware", "environment"]
    assert doc["format"] == JSON_FORMAT and doc["controller"] == "mpc-slow"
    assert doc["reference"] == {"name": "chirp", "amplitude": 0.2}
    assert doc["joint"] == _plain(s.joint) and list(doc["joint"]) == list(_plain(s.joint))
    assert doc["gains"] == {k: _plain(g) for k, g in s.gains_by_controller.items()}
    assert doc["gains"]["sp"]["omega_n"] == 12.5 and doc["gains"]["mpc-slow"]["Q_y"] == [2.0, 0.01]
    assert doc["gains"]["mpc-fast"] == _plain(PRESETS["mpc-fast"])  # untouched: its preset
    assert doc["run"] == {
        "speed": 0.5,
        "safety": False,
        "stop": "velocity",
        "tau_stop": None,
        "exaggeration": s.exaggeration,
    }
    assert doc["hardware"]["realism"] == "hardware" and doc["hardware"]["errors"]["K"] == -7.0
    assert doc["hardware"]["settings"]["sensor.delay"] == 2
    assert doc["environment"] == {
        "m_p": 1.0,
        "release_angle": 0.6,
        "tau_push": 10.0,
        "push": False,
        "wall": False,
        "q_wall": 0.2,
        "k_wall": 1e4,
    }


def test_round_trip_through_another_session() -> None:
    s = _session()
    text = s.to_json()
    t = LabSession()
    t.load_json(text)
    assert t.to_json() == text
    assert t.scenario == s.scenario and t.gains_by_controller == s.gains_by_controller
    assert t.realism == s.realism and t.realism.delay == 2 and t.realism.K == 800.0 * 0.93


def test_each_controllers_entry_is_its_scenario() -> None:
    """joint + a controller's gains + the reference, read by Scenario.from_settings, is that controller's setup."""
    s = _session()
    doc = json.loads(s.to_json())
    for name, gains in doc["gains"].items():
        flat = {**doc["joint"], **gains, "controller": name, "reference": "chirp", "amplitude": 0.2}
        sc = Scenario.from_settings(flat)
        assert sc.model == s.joint and sc.gains == s.gains_by_controller[name], name


def test_what_the_file_cannot_hold_the_session_refuses() -> None:
    """Ts, friction and gravity are fixed in the lab: ``set_value`` refuses them as ``load_json`` does."""
    import pytest

    from fjmpc_lab.errors import ParameterError

    s = LabSession()
    for name, value in (("d_q", 0.5), ("Ts", 1e-5), ("mgl", 3.0), ("d_theta", 1.0)):
        with pytest.raises(ParameterError, match=f"{name}.*fixed in the lab"):
            s.set_value(name, value)
    t = LabSession()
    t.load_json(s.to_json())  # what it saves, it loads
    assert t.to_json() == s.to_json()


def test_what_acts_on_the_link_is_saved_and_loaded() -> None:
    """The pendulum's values and the Interaction folder (a ticked wall with its place and stiffness)
    come back in another session; a file from before the entry loads with the folder's defaults,
    and a push beside a wall, or a wall beside a sticking gear, is refused with nothing changed."""
    import pytest

    from fjmpc_lab.engine.environment import Push, Wall
    from fjmpc_lab.errors import ParameterError

    s = LabSession("sp", "hold")
    for name, value in (("m_p", 2.5), ("release_angle", 0.9), ("q_wall", 0.15), ("k_wall", 2000.0), ("wall", True)):
        s.set_value(name, value)
    text = s.to_json()
    t = LabSession()
    t.load_json(text)
    assert t.runner.disturbance == Wall(q_wall=0.15, k_wall=2000.0)
    assert (t.m_p, t.release_angle, t.value("wall"), t.value("push")) == (2.5, 0.9, True, False)
    assert t.to_json() == text
    t.reset()
    assert t.runner.disturbance == Wall(q_wall=0.15, k_wall=2000.0)  # it stays through Reset, as ticked
    doc = json.loads(text)
    doc["environment"].update(wall=False, push=True, tau_push=-4.0)
    t.load_json(json.dumps(doc))
    assert t.runner.disturbance == Push(tau_push=-4.0, t_push=0.0)
    old = json.loads(text)
    del old["environment"]
    t.load_json(json.dumps(old))
    assert t.runner.disturbance is None and t.m_p == 1.0 and t.q_wall == 0.2
    before = t.to_json()
    for bad, name in (
        ({"push": True, "wall": True}, "environment.wall"),
        ({"k_wall": 1.0}, "k_wall"),
        ({"hammer": 1}, "environment.hammer"),
    ):
        doc = json.loads(text)
        doc["environment"].update(bad)
        with pytest.raises(ParameterError) as err:
            t.load_json(json.dumps(doc))
        assert err.value.name == name and "\n" not in str(err.value)
    doc = json.loads(text)
    doc["hardware"]["settings"].update({"plant.coulomb": 2.0, "plant.stiction": True})
    with pytest.raises(ParameterError) as err:
        t.load_json(json.dumps(doc))
    assert err.value.name == "environment.wall" and "plant.stiction" in str(err.value)
    assert t.to_json() == before  # nothing changed
