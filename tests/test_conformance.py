"""check_controller: every registered controller runs alike on every path; a controller without an
array law is stepped run by run, said so; one that keeps state never shares an object among runs."""

from __future__ import annotations

import contextlib
import logging

import numpy as np
import pytest

from fjmpc_lab.engine.controllers import CONTROLLERS, STATUS_OK, Controller, ControlOutput, register, unregister
from fjmpc_lab.engine.controllers.arrays import ArrayLaw, rows, stack
from fjmpc_lab.engine.controllers.registry import make_controller, stepped_alone
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import Step
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs import batch
from fjmpc_lab.runs.conformance import PATHS, TOL, ConformanceError, check_controller
from fjmpc_lab.runs.simulate import simulate
from fjmpc_lab.runs.trajectory import CSV_COLUMNS

PAPER = tuple(CONTROLLERS)  # the registered ones, before any test adds its own
KEPT = [c for c in CSV_COLUMNS if c != "qp_solve_s"]


@pytest.mark.parametrize("name", PAPER)
def test_every_registered_controller_conforms(name: str) -> None:
    """Batch, lockstep and the lab's batched runners equal simulate to 1e-9, with the array law."""
    report = check_controller(name)
    assert report.ok, str(report)
    assert report.vectorised and set(report.worst) == set(PATHS)
    assert max(report.worst.values()) < TOL and "every path equals simulate" in str(report)


class _LinkPD(Controller):
    """Test-only: link-side PD with gravity compensation, no array law (batches step it run by run)."""

    name = "test-link-pd"
    preset = {"omega_n": 3.0, "zeta": 1.0}
    uses = frozenset({"omega_n", "zeta"})

    def __init__(self, joint, gains):  # noqa: ANN001
        super().__init__(joint, gains)
        self.K_P = (joint.M + joint.B) * gains.omega_n**2
        self.K_D = 2.0 * gains.zeta * gains.omega_n * (joint.M + joint.B)

    def compute(self, x, r):  # noqa: ANN001, ANN201
        tau_m = self.joint.gravity(x[0]) + self.K_P * (r[0][0] - x[0]) - self.K_D * x[1]
        return ControlOutput(tau_m, tau_m, 0.0, 0.0, STATUS_OK)


class _NoGravityArrays(ArrayLaw["_Wrong"]):
    """A wrong array twin: it forgets the gravity term."""

    def __init__(self, ctrls, R=None):  # noqa: ANN001
        super().__init__(ctrls, R)
        self.K_P, self.K_D = stack([c.K_P for c in ctrls]), stack([c.K_D for c in ctrls])

    def step(self, y, r, k, alive):  # noqa: ANN001, ANN201
        tau_m = self.K_P * (rows(r, 0)[0] - y[0]) - self.K_D * y[1]
        z = np.zeros(self.n)
        return tau_m, tau_m, z, z, z


class _Wrong(_LinkPD):
    name = "test-wrong-arrays"
    array_law = _NoGravityArrays


class _IntegralPD(_LinkPD):
    """Test-only: _LinkPD with an integral of the link error, a state carried from step to step."""

    name = "test-integral-pd"
    stateless = False
    K_I = 20.0  # [N·m/(rad·s)]

    def __init__(self, joint, gains):  # noqa: ANN001
        super().__init__(joint, gains)
        self.integral = 0.0  # ∫(q_d − q) dt [rad·s]

    def compute(self, x, r):  # noqa: ANN001, ANN201
        self.integral += (r[0][0] - x[0]) * self.joint.Ts
        out = super().compute(x, r)
        tau_m = out.tau_m + self.K_I * self.integral
        return ControlOutput(tau_m, tau_m, 0.0, 0.0, STATUS_OK)


@contextlib.contextmanager
def _registered(cls: type[Controller]):  # noqa: ANN202
    """``cls`` registered inside the block, removed after it whatever happens."""
    register(cls)
    try:
        yield cls.name
    finally:
        unregister(cls.name)


def test_a_controller_without_an_array_law_is_stepped_run_by_run_and_said_so(caplog) -> None:  # noqa: ANN001
    """law_for falls back to each run's compute: counted, logged, and the runs still equal simulate."""
    with _registered(_LinkPD) as name:
        assert stepped_alone(name) and not stepped_alone("mpc-fast")
        law = batch.law_for([make_controller(name)] * 2)
        assert not law.vectorised and type(law).__name__ == "_Each"
        before = batch.runs_stepped_alone[name]
        with caplog.at_level(logging.DEBUG, logger="fjmpc_lab.runs.batch"):
            b = batch.simulate_batch(name, Step(0.3), runs=3, duration=0.3)
        assert batch.runs_stepped_alone[name] == before + 3
        assert any(name in m and "has no array_law" in m for m in caplog.messages)
        want = simulate(name, Step(0.3), duration=0.3)
        assert np.allclose(b.metrics["pos_rmse"], want.metrics["pos_rmse"], rtol=1e-9)
        report = check_controller(name).check()
        assert not report.vectorised and "run by run" in str(report)


def test_a_wrong_array_law_is_reported() -> None:
    """An array law without the gravity term: the gravity setup differs on the batch and lab paths, the
    report names them (the lockstep, on compute, agrees), and check() raises with it."""
    with _registered(_Wrong) as name:
        report = check_controller(name)
        assert not report.ok and report.vectorised
        assert any(f.startswith("batch [gravity") for f in report.failures)
        assert any(f.startswith("lab [gravity") for f in report.failures)
        assert not any(f.startswith(("lockstep", "batch [paper")) for f in report.failures)
        with pytest.raises(ConformanceError, match=f"{name}: .*disagreement"):
            report.check()


def test_a_stateful_controller_may_not_have_an_array_law() -> None:
    class Both(_IntegralPD):
        name = "test-stateful-arrays"
        array_law = _NoGravityArrays

    with pytest.raises(ValueError, match="keeps state between steps"):
        register(Both)
    assert "test-stateful-arrays" not in CONTROLLERS


def test_a_stateful_controller_gets_one_object_per_run() -> None:
    """Equal runs of a stateful controller each integrate their own error (a shared object would sum
    three runs' errors each step): each equals simulate; one object given for two runs is refused."""
    with _registered(_IntegralPD) as name:
        b = batch.simulate_batch(name, Step(0.3), runs=3, duration=0.6, keep_logs=True)
        assert b.trajectories is not None
        want = simulate(name, Step(0.3), duration=0.6)
        plain = simulate(_LinkPD(want.joint, want.gains), Step(0.3), duration=0.6)
        assert not np.allclose(want.q, plain.q, rtol=1e-3)  # the integral changes the run: sharing would show
        for tr in b.trajectories:
            for c in KEPT:
                assert np.allclose(tr.columns[c], want.columns[c], rtol=1e-9, atol=1e-9, equal_nan=True), c
        shared = make_controller(name)
        with pytest.raises(ParameterError, match="'controllers'"):
            batch.simulate_controllers([shared, shared], [Step(0.3)] * 2, [Realism()] * 2, duration=0.1)
        report = check_controller(name).check()
        assert not report.vectorised and set(report.worst) == set(PATHS)


def test_an_array_law_inherited_past_an_overridden_compute_is_not_used() -> None:
    """A subclass that changes compute but not the array law would step batches with its parent's law:
    it is stepped run by run instead, and still conforms; a subclass that changes only its preset keeps it."""

    class Stiffer(_Wrong):  # the parent's array law (any law) no longer describes this compute
        name = "test-overriding"

        def compute(self, x, r):  # noqa: ANN001, ANN201
            return super().compute(x, r)

    class Preset(_Wrong):
        name = "test-preset-only"
        preset = {"omega_n": 4.0, "zeta": 1.0}

    from fjmpc_lab.engine.controllers.arrays import stepped_alone_because

    assert stepped_alone_because(Stiffer) == "overrides compute below the array_law of _Wrong"
    assert stepped_alone_because(Preset) is None and stepped_alone_because(_LinkPD) == "has no array_law"
    assert stepped_alone_because(_IntegralPD) == "keeps state between steps"
    with _registered(Stiffer) as name:
        assert type(batch.law_for([make_controller(name)])).__name__ == "_Each"
        assert check_controller(name).check().vectorised is False
