"""The lab's Hardware folder without a browser: model errors in %, the realism preset, sensors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fjmpc_lab.engine.realism import REALISM
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.session.lab_session import COL, LabSession


def _steps(s: LabSession, n: int) -> None:
    with s.lock:
        s._record(s.runner.advance(n))


def test_a_model_error_moves_the_plant_and_never_the_controller() -> None:
    """error.K = −20 % makes the plant's K 0.8 × the model's; the controller keeps its model and
    its matrices; changing the model's K carries the plant along at the same error."""
    s = LabSession("mpc-fast", "step")
    H = s.controller.mpc.H.copy()
    ctrl = s.controller
    s.set_value("error.K", -20.0)
    assert s.runner.plant.params.K == pytest.approx(0.8 * 362.0, rel=1e-15)
    assert s.controller is ctrl and s.controller.joint.K == 362.0
    assert np.array_equal(s.controller.mpc.H, H)
    _steps(s, 300)
    rows = s.history.last()
    # the logged joint torque is the TRUE plant's: K_true (θ − q)
    assert np.allclose(rows[:, COL["tau"]], 0.8 * 362.0 * (rows[:, COL["theta"]] - rows[:, COL["q"]]), rtol=1e-12)
    s.set_value("K", 1000.0)
    assert s.runner.plant.params.K == pytest.approx(800.0, rel=1e-15)
    assert s.controller.joint.K == 1000.0


def test_the_hardware_preset_is_the_engines_and_the_ideal_one_undoes_it() -> None:
    s = LabSession("sp", "chirp")
    s.set_value("realism", "hardware")
    preset = REALISM["hardware"]
    r = s.realism
    assert r.K == pytest.approx(preset["plant.K"], rel=1e-12)  # the paper's joint: the preset's own K
    for name, value in preset.items():
        if name != "plant.K":
            assert s.value(name) == value, name
    assert s.value("error.K") == pytest.approx(100.0 * (preset["plant.K"] / 362.0 - 1.0))
    assert not r.sensors_ideal
    _steps(s, 200)
    rows = s.history.last()
    assert not np.array_equal(rows[:, COL["tau_meas"]], rows[:, COL["tau"]])  # noise and offset on τ
    s.set_value("realism", "ideal")
    assert s.realism.ideal and s.value("error.K") == 0.0


def test_bad_hardware_values_are_refused_and_the_run_goes_on() -> None:
    s = LabSession("mpc-fast", "septic")
    before = s.to_json()
    for name, value in [
        ("error.K", 60.0),
        ("error.K", float("nan")),
        ("sensor.dtau", "guess"),
        ("sensor.delay", 2.5),
        ("sensor.delay", 9),
        ("seed", -1),
        ("realism", "real"),
        ("sensor.tau_noise", 5.0),
        ("impact", 3),
        ("fast_rate", "printed"),
    ]:
        with pytest.raises(ParameterError) as exc:
            s.set_value(name, value)
        assert name in str(exc.value) and "\n" not in str(exc.value)
    assert s.to_json() == before
    _steps(s, 50)
    assert s.t > 0.0


def test_hardware_settings_survive_the_json_round_trip() -> None:
    s = LabSession("sp", "step")
    s.set_value("realism", "hardware")
    s.set_value("error.B", 10.0)
    s.set_value("sensor.dtau", "difference")
    text = s.to_json()
    t = LabSession()
    t.load_json(text)
    assert t.realism == s.realism and t.value("realism") == "hardware"
    bad = json.loads(text)
    bad["hardware"]["settings"]["sensor.delay"] = 1e9
    with pytest.raises(ParameterError, match="sensor.delay"):
        LabSession().load_json(json.dumps(bad))
