"""The arm's loop (runs/arm_run.py) and its per-joint references (engine/arm_reference.py):
checked against the single joint's references, a loop written out here, and the statics."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from fjmpc_lab.engine.arm import Arm, robot  # noqa: E402
from fjmpc_lab.engine.arm_control.base import ArmOutput  # noqa: E402
from fjmpc_lab.engine.arm_control.registry import arm_controller  # noqa: E402
from fjmpc_lab.engine.arm_reference import TORQUE_SHARE, amplitudes, make_arm_reference  # noqa: E402
from fjmpc_lab.engine.arm_schema import ARM_CSV, ARM_LOG, columns  # noqa: E402
from fjmpc_lab.engine.references import make_reference  # noqa: E402
from fjmpc_lab.errors import ParameterError  # noqa: E402
from fjmpc_lab.runs.arm_run import ArmRunner, simulate_arm  # noqa: E402


@pytest.fixture(scope="module")
def arm3() -> Arm:
    return Arm(robot("arm-3"))


# ---- references ----------------------------------------------------------------------------


def test_each_joint_follows_the_single_joints_reference_plus_its_offset() -> None:
    ref = make_arm_reference("septic", 3, amplitude=[0.1, -0.2, 0.3], offset=[0.0, 0.5, -0.1], T=0.8)
    t = np.linspace(0.0, 2.0, 57)
    r = ref.evaluate(t)
    assert r.shape == (57, 4, 3)
    for i, (a, o) in enumerate([(0.1, 0.0), (-0.2, 0.5), (0.3, -0.1)]):
        single = make_reference("septic", amplitude=a, T=0.8).evaluate(t)
        np.testing.assert_array_equal(r[:, 1:, i], single[:, 1:])  # q̇_d, q̈_d and the jerk q⃛_d
        np.testing.assert_allclose(r[:, 0, i], single[:, 0] + o, rtol=0, atol=1e-15)
    assert ref.final == pytest.approx((0.1, 0.3, 0.2))


def test_the_window_is_the_reference_at_the_next_periods() -> None:
    ref = make_arm_reference("chirp", 2, amplitude=0.1)
    w = ref.window(0.25, 7, Ts=1e-3)
    np.testing.assert_array_equal(w, ref.evaluate(0.25 + 1e-3 * np.arange(7)))


def test_default_amplitudes_keep_the_inverse_dynamics_within_the_share_of_tau_max(arm3: Arm) -> None:
    for kind in ("septic", "chirp", "sine"):
        ref = make_arm_reference(kind, 3, arm=arm3)
        r = ref.evaluate(np.arange(0.0, ref.duration, 1e-3))
        peak = np.zeros(3)
        for qd, dqd, ddqd in r[::3, :3]:  # (a grid other than the fit's 2 ms)
            tau = arm3.mass_matrix(qd) @ ddqd + arm3.B * ddqd + arm3.bias(qd, dqd)
            peak = np.maximum(peak, np.abs(tau))
        assert np.all(peak <= TORQUE_SHARE * arm3.tau_max * 1.01), (kind, peak)
    # the septic fits as it is, the 4 Hz chirp is scaled down (module docstring)
    assert amplitudes(make_arm_reference("septic", 3, arm=arm3)) == (0.26,) * 3
    assert max(amplitudes(make_arm_reference("chirp", 3, arm=arm3))) < 0.15


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kind": "zigzag", "n": 2}, "reference"),
        ({"kind": "septic", "n": 0}, "joints"),
        ({"kind": "septic", "n": 3, "amplitude": [0.1, 0.2]}, "amplitude"),
        ({"kind": "septic", "n": 2, "amplitude": [0.1, 99.0]}, "amplitude[2]"),
        ({"kind": "septic", "n": 2, "offset": [0.1, float("nan")]}, "offset[2]"),
        ({"kind": "septic", "n": 2, "Tx": 1.0}, "septic.Tx"),
    ],
)
def test_bad_reference_input_names_the_parameter(kwargs: dict, name: str) -> None:
    kind, n = kwargs.pop("kind"), kwargs.pop("n")
    with pytest.raises(ParameterError) as info:
        make_arm_reference(kind, n, **kwargs)
    assert info.value.name == name
    assert "\n" not in str(info.value)


# ---- the loop ------------------------------------------------------------------------------


class _HoldSprings:
    """τ_m = τ measured: the motor balances its spring, so at the static equilibrium nothing moves."""

    name = "hold"
    preview = 0

    def compute(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        z = np.zeros(y.shape[1])
        return ArmOutput(y[4].copy(), z, z, 0.0, 0)


def test_the_runner_starts_at_rest_with_the_springs_holding_gravity(arm3: Arm) -> None:
    ref = make_arm_reference("hold", 3, amplitude=0.0, offset=[0.4, -0.3, 0.2])
    run = ArmRunner("arm-3", _HoldSprings(), reference=ref, fast=False)
    q0 = np.array([0.4, -0.3, 0.2])
    np.testing.assert_allclose(run.x[:3], q0)
    # K(θ − q) = g(q): the springs carry the links' weight
    np.testing.assert_allclose(arm3.K * (run.x[6:9] - run.x[:3]), arm3.gravity(q0), rtol=1e-12)
    run.step(200)
    np.testing.assert_allclose(run.x[:3], q0, atol=1e-9)
    np.testing.assert_allclose(run.x[3:6], 0.0, atol=1e-8)


def test_the_runner_is_the_loop_written_out(arm3: Arm) -> None:
    ref = make_arm_reference("septic", 3, amplitude=[0.3, -0.2, 0.4], T=0.3, t0=0.05)
    run = ArmRunner("arm-3", "motor-pd", reference=ref, fast=False)
    run.step(150)
    run.step(100)  # in two calls: the log and the reference table carry on
    ctl = arm_controller("motor-pd", arm3)
    x = run.rows()[0, :12].copy()
    for k in range(250):
        t = 1e-3 * k
        y = np.vstack([x.reshape(4, 3), arm3.K * (x[6:9] - x[:3]), arm3.K * (x[9:] - x[3:6])])
        out = ctl.compute(y, ref.evaluate(np.array([t])))
        row = run.rows()[k]
        np.testing.assert_array_equal(row[:12], x)
        np.testing.assert_array_equal(row[12:15], out.tau_m)
        x = arm3.step(x, np.clip(out.tau_m, -arm3.tau_max, arm3.tau_max))
    np.testing.assert_array_equal(run.x, x)
    assert run.k == 250 and run.t == pytest.approx(0.25)
    assert run.rows().shape == (250, len(columns(ARM_LOG, 3)))
    first = run.rows()
    run.reset()
    assert run.k == 0 and len(run.rows()) == 0
    run.step(250)
    np.testing.assert_array_equal(run.rows(), first)  # reset: the same run again


def test_bad_runner_input_names_the_parameter() -> None:
    cases = [
        (lambda: ArmRunner("arm-9", "motor-pd"), "robot"),
        (lambda: ArmRunner("arm-2", "mpc-huge"), "controller"),
        (lambda: ArmRunner("arm-2", "motor-pd", x0=np.zeros(7)), "x0"),
        (lambda: ArmRunner("arm-2", "motor-pd", reference=make_arm_reference("step", 3)), "reference"),
        (lambda: ArmRunner("arm-2", "motor-pd", fast=False).step(-1), "steps"),
        (lambda: simulate_arm("arm-2", "motor-pd", "septic", duration=-1.0, fast=False), "duration"),
        (lambda: simulate_arm("arm-2", "motor-pd", 3.0, fast=False), "reference"),  # type: ignore[arg-type]
        (lambda: simulate_arm("arm-2", "motor-pd", "zigzag", fast=False), "reference"),
    ]
    for make, name in cases:
        with pytest.raises(ParameterError) as info:
            make()
        assert info.value.name == name


def test_the_trajectory_csv_has_the_schemas_columns(tmp_path) -> None:
    tr = simulate_arm("arm-2", "motor-pd", "step", duration=0.05, fast=False)
    names = columns(ARM_CSV, 2)
    assert names[:5] == ("t", "q_d_1", "q_d_2", "dq_d_1", "dq_d_2") and names[-2:] == ("qp_solve_s", "qp_status")
    path = tr.to_csv(tmp_path / "arm.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header) == names
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (50, len(names))
    np.testing.assert_allclose(data, tr.data, rtol=1e-9, atol=1e-300)
    K = robot("arm-2").K
    tau = tr.joint("tau")
    np.testing.assert_allclose(tau, np.array(K) * (tr.joint("theta") - tr.joint("q")), rtol=1e-12)
    m = tr.metrics
    e = tr.column("q_d_2") - tr.column("q_2")
    assert m["rmse_q_2"] == pytest.approx(np.sqrt(np.mean(e**2)))
    assert m["peak_tau_m_1"] == pytest.approx(np.abs(tr.column("tau_m_1")).max())
    assert np.isnan(m["qp_solve_median_s"])  # motor-PD solves no QP


def test_the_fast_plant_runs_the_same_loop() -> None:
    """The default plant (``FastArm``) and Pinocchio's ``Arm`` give the same closed-loop run to rounding."""
    pytest.importorskip("casadi")
    ref = make_arm_reference("septic", 3, amplitude=[0.3, -0.2, 0.4], T=0.3, t0=0.05)
    fast = ArmRunner("arm-3", "motor-pd", reference=ref)
    slow = ArmRunner("arm-3", "motor-pd", reference=ref, fast=False)
    assert type(fast.arm).__name__ == "FastArm" and type(slow.arm).__name__ == "Arm"
    fast.step(400)
    slow.step(400)
    np.testing.assert_allclose(fast.rows(), slow.rows(), rtol=0, atol=1e-9)
    assert np.abs(fast.rows()[:, :3]).max() > 0.1  # it moved
