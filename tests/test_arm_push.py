"""The known push on the arm's last link (``engine.arm_push``): its torque, and the stiffness SP shows it."""

from __future__ import annotations

import numpy as np
import pytest

from fjmpc_lab.cli import main
from fjmpc_lab.engine.arm_control.sp import ArmSPLaw
from fjmpc_lab.engine.arm_push import ArmPush
from fjmpc_lab.engine.arm_reference import make_arm_reference
from fjmpc_lab.engine.controllers import PRESETS
from fjmpc_lab.engine.environment import Push
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.arm_run import ArmRunner


def _held(robot: str, controller: str, push: ArmPush, **kw: object) -> ArmRunner:
    run = ArmRunner(robot, controller, disturbance=push, **kw)  # type: ignore[arg-type]
    run.reference = make_arm_reference("hold", run.n, arm=run.arm)
    run.reset()
    return run


@pytest.mark.parametrize("robot", ["arm-1", "arm-3"])
def test_the_last_joint_receives_the_single_joints_push_however_the_arm_moves(robot: str) -> None:
    """A point of the last link moves along n at r·q̇_n from the last joint: its lever on that joint
    is r at every q, so the last joint's τ_ext is ``Push.torque`` exactly (on one link, all of it)."""
    push = Push(tau_push=3.0, t_push=0.2004, t_release=0.4507)  # (both inside a period: the per-period mean)
    run = ArmRunner(robot, "motor-pd", disturbance=ArmPush(push))
    run.step(600)
    tr = run.trajectory()
    want = push.torque(tr.column("t"), run.Ts, 1.0)
    np.testing.assert_allclose(tr.joint("tau_ext")[:, -1], want, rtol=1e-12, atol=1e-12)
    assert np.ptp(tr.joint("q")[:, -1]) > 0.01  # it moved under the push
    on = np.nonzero(want)[0]
    assert on[0] == 200 and on[-1] == 450
    # the other joints: the lever J(q)ᵀn of the period's start, the force τ_push/r
    s = run.strike
    for k in (200, 300, 450):
        np.testing.assert_allclose(tr.joint("tau_ext")[k], s.lever(tr.joint("q")[k]) * want[k] / s.r, rtol=1e-12)


def test_under_sp_at_rest_the_arm_yields_with_the_stiffness_the_law_asks_for() -> None:
    """SP's link law (10) on the arm: at rest, (M(q) + B_d)·ω_n²·(q − q_d) = τ_ext(q), a coupled
    stiffness matrix (the torque loop leaves τ = τ_d, friction is nil at θ̇ = 0)."""
    run = _held("arm-3", "sp", ArmPush(Push(tau_push=2.0, t_push=0.5)))
    run.step(8000)
    tr = run.trajectory()
    q, dq = tr.joint("q")[-1], tr.joint("dq")[-1]
    assert np.abs(dq).max() < 1e-6  # at rest
    gains = PRESETS["sp"]
    K_q = (run.arm.mass_matrix(q) + np.diag(ArmSPLaw(run.arm, gains).B_d)) * gains.omega_n**2
    ext = run.strike.lever(q) * run.strike.F  # the push at the final configuration
    np.testing.assert_allclose(K_q @ (q - tr.joint("q_d")[-1]), ext, rtol=1e-6)
    assert np.abs(q).min() > 0.005  # every joint yields
    assert abs(K_q[0, 1]) > 0.1 * K_q[1, 1]  # and M(q) couples them


def test_mpc_fast_with_a_push_is_the_same_run_with_and_without_its_flat_c_path() -> None:
    push = ArmPush(Push(tau_push=1.0, t_push=0.3004, t_release=0.5))
    flat, loop = (_held("arm-3", "mpc-fast", push, flat=f) for f in (True, False))
    for r in (flat, loop):
        r.step(800)
    assert flat.flat_periods > 500 and loop.flat_periods == 0  # C before and after the push
    a, b = flat.trajectory(), loop.trajectory()
    keep = [i for i, c in enumerate(a.names) if c != "qp_solve_s"]
    np.testing.assert_allclose(a.data[:, keep], b.data[:, keep], rtol=0, atol=1e-12)
    assert np.abs(a.joint("q")[500]).max() > 1e-3


def test_bad_pushes_are_refused_in_one_line() -> None:
    with pytest.raises(ParameterError, match="'push_point'"):
        ArmPush(point=-0.1)
    with pytest.raises(ParameterError, match="'push'"):
        ArmPush(push=3.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="'t_release'"):
        ArmPush(Push(t_push=1.0, t_release=0.5))


def test_run_with_the_push_prints_how_far_the_joints_yield_and_writes_tau_ext(tmp_path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "P.csv"
    args = ["run", "--robot", "arm-2", "--controller", "sp", "--reference", "hold", "--disturbance", "push"]
    assert main([*args, "--duration", "1", "--set", "tau_push=1.5", "t_push=0.2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "push of " in text and "q − q_d = (" in text
    header = out.read_text().splitlines()[0].split(",")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data[199, header.index("tau_ext_2")] == 0.0 and data[200:, header.index("tau_ext_2")] == pytest.approx(1.5)


def test_mpc_fast_with_its_observer_yields_with_the_asked_stiffness_and_without_it_does_not() -> None:
    """With K_O > 0 the momentum observer's r converges to τ_ext and MPC-fast's (14) carries it: at
    rest (M(q) + B_d)·ω_n²·(q − q_d) = τ_ext(q), as SP's. With K_O = 0 (eq. 14 as printed) the
    shoulder yields against the push (the README's table)."""
    import dataclasses

    from fjmpc_lab.engine.arm_control.mpc_fast import ArmMPCFastObserved

    push = ArmPush(Push(tau_push=2.0, t_push=0.5))
    gains = dataclasses.replace(PRESETS["mpc-fast"], K_O=50.0)
    run = _held("arm-3", "mpc-fast", push, gains=gains)
    assert isinstance(run.controller, ArmMPCFastObserved) and run.flat_periods == 0
    run.step(8000)
    tr = run.trajectory()
    q = tr.joint("q")[-1]
    ext = run.strike.lever(q) * run.strike.F
    np.testing.assert_allclose(run.controller.r, ext, rtol=1e-9)
    K_q = (run.arm.mass_matrix(q) + np.diag(ArmSPLaw(run.arm, gains).B_d)) * gains.omega_n**2
    np.testing.assert_allclose(K_q @ (q - tr.joint("q_d")[-1]), ext, rtol=1e-9)
    plain = _held("arm-3", "mpc-fast", push)
    plain.step(8000)
    dq = plain.trajectory().joint("q")[-1] - plain.trajectory().joint("q_d")[-1]
    assert dq[0] < 0.0 < ext[0]  # against the push


def test_the_arms_eigenvalues_refuse_the_observer_in_one_line() -> None:
    import dataclasses

    from fjmpc_lab.analysis.arm_eigen import controller_separation
    from fjmpc_lab.engine.arm import Arm, robot

    gains = dataclasses.replace(PRESETS["mpc-fast"], K_O=50.0)
    with pytest.raises(ParameterError, match="'K_O'"):
        controller_separation(Arm(robot("arm-2")), "mpc-fast", gains)
