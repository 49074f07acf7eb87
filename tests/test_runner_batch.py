"""Live runners advanced together (``RunnerBatch``) against each advanced alone.

The lab's scheduler steps its sessions in chunks of a tick's due steps; batched, each
runner must end in the state, with the log, that its own ``Runner.advance`` gives.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fjmpc_lab.engine.controllers import CONTROLLERS, PRESETS, make_controller
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.environment import Push
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import Chirp, Septic, Step
from fjmpc_lab.engine.safety import SafetyEnvelope
from fjmpc_lab.engine.schema import LOG_COLUMNS
from fjmpc_lab.runs.runner_batch import RunnerBatch, batchable
from fjmpc_lab.runs.simulate import Runner

#: every logged column but the QP's wall time (the batch's, shared among its runs)
COMPARED = [i for i, c in enumerate(LOG_COLUMNS) if c != "qp_solve_s"]


def _runners(name: str) -> list[Runner]:
    """Four runners of one structure: other gains, a tight torque limit, gravity, a model error,
    another reference, the pendulum's pulse, a known push, the envelope off for one."""
    g = PRESETS[name]
    setups = [
        (JointParams(), g, Septic(0.4, T=0.3, t0=0.1), None, Realism(), True),
        (JointParams(tau_max=25.0), dataclasses.replace(g, omega_n=22.0), Chirp(0.15, T=1.0), None, Realism(), True),
        (JointParams(mgl=5.0), g, Step(0.3), PendulumImpact(t_impact=0.3), Realism(K=320.0, coulomb=1.0), False),
        (JointParams(K=200.0), g, Step(0.26), Push(5.0, t_push=0.2004, t_release=0.6105), Realism(), True),
    ]
    return [
        Runner(make_controller(name, j, gains), ref, disturbance=d, realism=re, safety=SafetyEnvelope(enabled=on))
        for j, gains, ref, d, re, on in setups
    ]


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_runners_advanced_together_equal_each_advanced_alone(name: str) -> None:
    """Chunks of different lengths per runner (0 included), 0.9 s: the same states, logs and stops."""
    together, alone = _runners(name), _runners(name)
    assert len({batchable(r) for r in together}) == 1
    batch = RunnerBatch()
    rng = np.random.default_rng(5)
    limited = 0
    for _ in range(60):
        steps = [int(v) for v in rng.integers(0, 30, len(together))]
        blocks = batch.advance(together, steps)
        for i, (r, n) in enumerate(zip(alone, steps, strict=True)):
            b = r.advance(n)
            a = blocks[i]
            assert len(a.t) == len(b.t) and np.array_equal(a.t, b.t), (name, i)
            assert np.allclose(a.log[:, COMPARED], b.log[:, COMPARED], rtol=1e-9, atol=1e-9), (name, i)
            assert np.array_equal(a.r, b.r) and np.array_equal(a.tau_ext, b.tau_ext)
            assert (a.stop is None) == (b.stop is None) and (a.stop is None or a.stop == b.stop), (name, i)
            assert np.allclose(together[i].x, r.x, rtol=1e-9, atol=1e-9) and together[i].k == r.k
            limited += int(np.sum(np.abs(b.log[:, LOG_COLUMNS.index("tau_m_cmd")]) > r.plant.params.tau_max))
    assert limited > 0  # some command left the torque limit
    assert together[1].k > 600 and all(r.k == a.k for r, a in zip(together, alone, strict=True))


def test_runners_with_state_advanced_together_equal_each_alone() -> None:
    """MPC-fast with its τ_ext observer (state between steps) under a push: batched, each runner
    steps through its own compute and ends as it does alone."""
    gains = dataclasses.replace(PRESETS["mpc-fast"], K_O=50.0)

    def runners() -> list[Runner]:
        return [
            Runner(
                make_controller("mpc-fast", None, gains), Septic(0.1 * (i + 1)), disturbance=Push(3.0 * i, t_push=0.1)
            )
            for i in range(3)
        ]

    together, alone = runners(), runners()
    batch = RunnerBatch()
    for n in (7, 100, 0, 393):
        blocks = batch.advance(together, [n] * 3)
        for i, r in enumerate(alone):
            b = r.advance(n)
            assert np.allclose(blocks[i].log[:, COMPARED], b.log[:, COMPARED], rtol=1e-9, atol=1e-9)
    assert [c.controller.r for c in together] == pytest.approx([c.controller.r for c in alone], abs=1e-9)
    assert together[2].controller.r == pytest.approx(6.0, abs=0.05)  # it has estimated the push


def test_a_safety_stop_ends_one_runner_only() -> None:
    """A runner whose link is thrown outside the envelope stops with the message its own advance gives."""
    together, alone = _runners("mpc-fast")[:2], _runners("mpc-fast")[:2]
    for rs in (together, alone):
        rs[0].x = (0.0, 40.0, 0.0, 0.0)
    blocks = RunnerBatch().advance(together, [10, 10])
    b0, b1 = alone[0].advance(10), alone[1].advance(10)
    assert blocks[0].stop is not None and blocks[0].stop == b0.stop and len(blocks[0].t) == len(b0.t) == 1
    assert blocks[1].stop is None and len(blocks[1].t) == len(b1.t) == 10
    assert RunnerBatch().advance(together, [5, 5])[0].t.size == 0  # stopped: no more steps


def test_the_measured_loop_is_not_batched() -> None:
    """Sensor effects or the collision keep a runner to its own advance."""
    c = make_controller("mpc-fast", JointParams())
    assert batchable(Runner(c, Step(0.3))) is not None
    assert batchable(Runner(c, Step(0.3), realism=Realism(tau_noise=0.1))) is None
    assert batchable(Runner(c, Step(0.3), realism=Realism(impact="collision"), disturbance=PendulumImpact())) is None
