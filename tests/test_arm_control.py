"""The five controllers on the n-joint arm: they hold and track, keep their torque limits, and
are the single joint's controllers where the arm is n uncoupled joints (n = 1, or a constant
diagonal M(q))."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fjmpc_lab.engine.arm import Arm, ArmParams, robot
from fjmpc_lab.engine.arm_control import ARM_CONTROLLERS, arm_controller
from fjmpc_lab.engine.arm_control.mpc_slow import ArmMPCSlow
from fjmpc_lab.engine.arm_control.sp import fast_inertia
from fjmpc_lab.engine.controllers import PRESETS, make_controller
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.errors import ParameterError


def _measure(arm: Arm, x: np.ndarray) -> np.ndarray:
    """y (6, n): q, q̇, θ, θ̇ and the spring's τ = K(θ − q), τ̇ = K(θ̇ − q̇)."""
    q, dq, th, dth = x.reshape(4, arm.n)
    return np.vstack([q, dq, th, dth, arm.K * (th - q), arm.K * (dth - dq)])


def _sine_rows(t: float, rows: int, Ts: float, amp: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(rows, 4, n) of q_d = amp·sin(w t) and its three derivatives at t, t + Ts, …"""
    tt = t + Ts * np.arange(rows)[:, None]
    s, c = np.sin(w * tt), np.cos(w * tt)
    return np.stack([amp * s, amp * w * c, -amp * w * w * s, -amp * w**3 * c], axis=1)


def _run(arm: Arm, name: str, q_d: np.ndarray, steps: int, keep: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """From rest at q = 0 towards the constant q_d: the final state (every state with ``keep``) and
    each step's unclipped command."""
    ctrl = arm_controller(name, arm)
    r = np.zeros((ctrl.preview + 1, 4, arm.n))
    r[:, 0] = q_d
    x = np.zeros(4 * arm.n)
    commands = np.empty((steps, arm.n))
    states = np.empty((steps, 4 * arm.n))
    for k in range(steps):
        out = ctrl.compute(_measure(arm, x), r)
        commands[k] = out.tau_m
        x = states[k] = arm.step(x, arm.clip(out.tau_m))
    return (states if keep else x), commands


@pytest.fixture(scope="module")
def arm3() -> Arm:
    return Arm(robot("arm-3"))


@pytest.mark.parametrize("name", list(ARM_CONTROLLERS))
def test_each_controller_holds_arm3_at_rest_and_tracks_a_small_step(arm3: Arm, name: str) -> None:
    x, commands = _run(arm3, name, np.zeros(3), 50)
    assert np.abs(x).max() < 1e-12 and np.abs(commands).max() < 1e-9  # the hanging arm stays put
    q_d = np.array([0.05, -0.04, 0.03])
    if name == "mpc-slow":
        # the joint's own MPC-slow rings on a step for seconds (Table I weights, horizon 50 ms, no
        # terminal cost: a 0.26 rad step overshoots to 0.39, then 0.14, 0.36, …); on the arm it
        # must ring the same way: decaying, not settled in 1.5 s
        x, commands = _run(arm3, name, q_d, 3000, keep=True)
        err = np.abs(x[:, :3] - q_d).max(axis=1)
        assert err[2000:].max() < 0.6 * err[300:1300].max() < 0.6 * 0.05, (err[300:1300].max(), err[2000:].max())
        x = x[-1]
    else:
        x, commands = _run(arm3, name, q_d, 1500)
        assert np.abs(x[:3] - q_d).max() < 2e-3, x[:3]
        assert np.abs(x[3:6]).max() < 0.1  # settled: a 0.05 rad swing at the 4.7 Hz mode is 1.5 rad/s
    assert (np.abs(commands) <= arm3.tau_max + 1e-9).all(), np.abs(commands).max(axis=0)


def _uncoupled_urdf(tmp_path) -> str:  # noqa: ANN001
    """Two links of isotropic inertia with their COMs on both axes, axes z then x: M(q) is the
    constant diag(I₁ + I₂, I₂) and there is neither Coriolis nor gravity."""

    def link(name: str, m: float, i: float) -> str:
        return (
            f'<link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="{m}"/>'
            f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        )

    def joint(name: str, parent: str, child: str, axis: str) -> str:
        return (
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 0"/><axis xyz="{axis}"/>'
            '<limit lower="-3" upper="3" effort="100" velocity="8"/></joint>'
        )

    text = (
        '<?xml version="1.0"?><robot name="uncoupled"><link name="base"/>'
        + link("l1", 3.0, 0.7)
        + link("l2", 2.0, 0.3)
        + joint("j1", "base", "l1", "0 0 1")
        + joint("j2", "l1", "l2", "1 0 0")
        + "</robot>"
    )
    path = tmp_path / "uncoupled.urdf"
    path.write_text(text)
    return str(path)


def _compare_to_joints(
    arm: Arm, name: str, joints: list[JointParams], steps: int, amp: np.ndarray, **changes: object
) -> int:
    """Run ``name`` (its preset with ``changes``) on ``arm`` along sines; at every step each joint's
    command must be the single joint's controller's on that joint's measurement (1e-9 N·m).
    Returns the steps at a limit."""
    gains = dataclasses.replace(PRESETS[name], **changes)
    ctrl = arm_controller(name, arm, gains)
    if isinstance(ctrl, ArmMPCSlow):  # each joint with its scaled input weight (mpc_slow's doc)
        singles = [
            make_controller(name, j, dataclasses.replace(gains, Q_u=(float(w),)))
            for j, w in zip(joints, ctrl.input_weights(), strict=True)
        ]
    else:
        singles = [make_controller(name, j, gains) for j in joints]
    w = np.array([9.0, 13.0, 17.0])[: arm.n]
    x = np.zeros(4 * arm.n)
    Ts = arm.params.Ts
    at_limit = 0
    for k in range(steps):
        y = _measure(arm, x)
        r = _sine_rows(k * Ts, ctrl.preview + 1, Ts, amp, w)
        out = ctrl.compute(y, r)
        for i, single in enumerate(singles):
            assert single.preview == ctrl.preview
            ref = single.compute(list(y[:, i]), r[:, :, i].tolist())
            assert ref.tau_m == pytest.approx(out.tau_m[i], abs=1e-9), (k, i)
            assert ref.tau_m_slow == pytest.approx(out.tau_m_slow[i], abs=1e-9), (k, i)
        at_limit += int((np.abs(out.tau_m) >= arm.tau_max - 1e-9).any())
        x = arm.step(x, arm.clip(out.tau_m))
    return at_limit


_VARIANTS = [(name, {}) for name in ARM_CONTROLLERS] + [
    ("mpc-fast", {"fast_rate": "literal"}),
    ("mpc-fast", {"K_O": 50.0}),  # (the τ_ext observer: the joint's MPCFastObserved on each joint)
    ("mpc-slow", {"slow_inertia": "shaped"}),
    ("mpc-slow", {"preview": False}),
    ("mpc-full", {"full_outputs": "dtheta", "preview": False}),
    ("mpc-full", {"full_ref": "quasistatic"}),
    ("mpc-full", {"full_ref": "quasistatic", "full_outputs": "dtheta"}),
    ("mpc-full", {"terminal_cost": False, "N_C": 3}),
]


@pytest.mark.parametrize(("name", "changes"), _VARIANTS)
def test_on_a_constant_diagonal_M_each_controller_is_n_single_joint_controllers(
    tmp_path,  # noqa: ANN001
    name: str,
    changes: dict[str, object],
) -> None:
    """MPC-fast's n QPs, and MPC-slow's and MPC-full's one QP of n·N_C inputs, separate into the
    single joint's QPs when nothing couples the links (each with its gains' options)."""
    params = ArmParams(_uncoupled_urdf(tmp_path), K=(362.0, 150.0), B=(0.598, 0.2), tau_max=(25.0, 6.0))
    arm = Arm(params)
    for q in (np.zeros(2), np.array([0.7, -1.1])):  # the reference's premise, checked
        np.testing.assert_allclose(arm.mass_matrix(q), np.diag([1.0, 0.3]), atol=1e-12)
        np.testing.assert_allclose(arm.bias(q, np.array([2.0, -3.0])), 0.0, atol=1e-12)
    joints = [
        JointParams(M=M, B=B, K=K, tau_max=t, Ts=params.Ts)
        for M, B, K, t in zip(fast_inertia(arm), params.B, params.K, params.tau_max, strict=True)
    ]
    at_limit = _compare_to_joints(arm, name, joints, 600, np.array([0.4, 0.3]), **changes)
    if name == "mpc-fast":
        assert at_limit > 20  # the QPs' bounds were active, not only their unconstrained minimisers


@pytest.mark.parametrize(
    ("name", "changes"),
    [("motor-pd", {}), ("sp", {}), ("mpc-fast", {}), ("mpc-fast", {"K_O": 50.0}), ("mpc-slow", {})],
)
def test_on_the_one_link_arm_each_controller_is_the_single_joint_s(name: str, changes: dict[str, object]) -> None:
    arm = Arm(robot("arm-1"))
    mgl = float(arm.gravity(np.array([math.pi / 2]))[0])  # g(q) = mgl·sin q
    M = float(arm.mass_matrix(np.zeros(1))[0, 0])
    p = arm.params
    joint = JointParams(M=M, B=p.B[0], K=p.K[0], tau_max=p.tau_max[0], Ts=p.Ts, mgl=mgl)
    _compare_to_joints(arm, name, [joint], 400, np.array([0.5]), **changes)


@pytest.mark.parametrize(
    ("name", "gains", "parameter"),
    [
        ("pid", None, "controller"),
        ("sp", {"omega_n": 15.0}, "gains"),
        ("mpc-full", dataclasses.replace(PRESETS["mpc-full"], Q_y=(1.0, 1.0)), "Q_y"),
        ("mpc-slow", dataclasses.replace(PRESETS["mpc-slow"], Q_y=(1.0, 1.0, 1.0)), "Q_y"),
        ("mpc-full", dataclasses.replace(PRESETS["mpc-full"], Q_u=(1e-6,) * 5), "Q_u"),
        ("mpc-fast", dataclasses.replace(PRESETS["mpc-fast"], Q_y=(1.0,)), "Q_y"),
    ],
)
def test_bad_controller_names_and_gains_are_refused_in_one_line(
    arm3: Arm, name: str, gains: object, parameter: str
) -> None:
    with pytest.raises(ParameterError) as err:
        arm_controller(name, arm3, gains)  # type: ignore[arg-type]
    text = str(err.value)
    assert f"'{parameter}'" in text and "\n" not in text
    if parameter == "controller":
        assert all(n in text for n in ARM_CONTROLLERS)


def test_mpc_full_s_coupled_qp_is_solved_alike_by_a_second_solver(arm3: Arm) -> None:
    """One QP of n·N_C = 15 inputs with its bounds active: DAQP and qpOASES (both exact active-set
    methods) give the same command on the same measurements, step after step."""
    pytest.importorskip("casadi")
    gains = PRESETS["mpc-full"]
    ctrl = arm_controller("mpc-full", arm3, gains)
    other = arm_controller("mpc-full", arm3, dataclasses.replace(gains, solver="qpoases"))
    assert ctrl.mpc.H.shape == (3 * gains.N_C, 3 * gains.N_C)
    r = np.zeros((ctrl.preview + 1, 4, 3))
    r[:, 0] = [0.6, -0.5, 0.4]  # far enough that every joint's drive saturates at first
    x = np.zeros(12)
    at_limit = 0
    for _ in range(150):
        y = _measure(arm3, x)
        out, ref = ctrl.compute(y, r), other.compute(y, r)
        assert out.status == ref.status == 0
        np.testing.assert_allclose(out.tau_m, ref.tau_m, rtol=0, atol=1e-6)
        at_limit += int((np.abs(out.tau_m) >= arm3.tau_max - 1e-9).any())
        x = arm3.step(x, arm3.clip(out.tau_m))
    assert at_limit > 30


def test_an_arm_with_its_own_rigid_body_terms_has_them_used() -> None:
    """A compiled twin (``FastArm.rigid_body()``) replaces Pinocchio in the controllers; here a
    spy on Pinocchio's terms counts the calls and the command is the same."""
    from fjmpc_lab.engine.arm_control.rigid import RigidBody

    calls: list[str] = []

    class Spy(RigidBody):
        def rnea(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
            calls.append("rnea")
            return super().rnea(q, dq, ddq)

    class OwnTerms(Arm):
        def rigid_body(self) -> Spy:
            return Spy(self.params.urdf)

    own, plain = OwnTerms(robot("arm-2")), Arm(robot("arm-2"))
    y = _measure(plain, np.array([0.1, -0.2, 0.3, 0.1, 0.11, -0.19, 0.2, 0.0]))
    r = np.zeros((2, 4, 2))
    a, b = arm_controller("mpc-fast", own).compute(y, r), arm_controller("mpc-fast", plain).compute(y, r)
    assert calls == ["rnea"]
    np.testing.assert_array_equal(a.tau_m, b.tau_m)


def _diff(f, t: np.ndarray, h: float) -> np.ndarray:  # noqa: ANN001
    """f'(t) by the fourth-order central difference (error ~h⁴ f⁽⁵⁾/30)."""
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


def test_mpc_full_s_consistent_reference_is_the_arm_s_inverse_dynamics_along_q_d(arm3: Arm) -> None:
    """Along a septic away from the hanging pose (gravity, C q̇ and a varying M all in play):
    K(θ_ref − q_d) = M(q_d)q̈_d + C(q_d, q̇_d)q̇_d + g(q_d) (eq. 1, Pinocchio's M and bias), θ̇_ref
    is θ_ref's rate, and the motor torque eq. (2) then asks, B θ̈_ref + K(θ_ref − q_d) + D_θ θ̇_ref,
    drives the arm (DOP853) along q_d."""
    from scipy.integrate import solve_ivp

    from fjmpc_lab.engine.arm_reference import make_arm_reference

    ctrl = arm_controller("mpc-full", arm3)
    assert ctrl.consistent  # the default, as the joint's
    T, t0 = 0.6, 0.05
    ref = make_arm_reference("septic", 3, amplitude=[0.6, -0.8, 0.9], offset=[0.3, 0.5, -0.2], T=T, t0=t0)

    def states(t: np.ndarray) -> np.ndarray:
        return ctrl.reference_states(ref.evaluate(np.atleast_1d(t)))

    t = np.linspace(t0 + 0.01, t0 + T - 0.01, 117)  # inside the septic (its q⁗_d jumps at the ends)
    rows, z = ref.evaluate(t), states(t)
    np.testing.assert_array_equal(z[:, :2], rows[:, :2])
    for (qd, dqd, ddqd, _), th in zip(rows, z[:, 2], strict=True):
        np.testing.assert_allclose(arm3.K * (th - qd), arm3.mass_matrix(qd) @ ddqd + arm3.bias(qd, dqd), atol=1e-10)
    np.testing.assert_allclose(z[:, 3], _diff(lambda s: states(s)[:, 2], t, 1e-3), rtol=0, atol=1e-7)

    B, K, D = arm3.B, arm3.K, arm3.d_theta

    def tau_m(s: float) -> np.ndarray:
        (_, _, th, dth) = states(s)[0]
        ddth = _diff(lambda u: states(u)[:, 3], np.array([s]), 1e-3)[0]
        return B * ddth + K * (th - ref.evaluate(np.array([s]))[0, 0]) + D * dth

    x0 = states(t[0])[0].ravel()
    sol = solve_ivp(
        lambda s, x: arm3.derivative(x, tau_m(s)), (t[0], t[-1]), x0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t
    )
    assert sol.success
    np.testing.assert_allclose(sol.y[:3].T, rows[:, 0], rtol=0, atol=1e-7)
    assert np.abs(rows[:, 0] - rows[0, 0]).max() > 0.5  # it moved


def test_mpc_full_s_reference_states_kept_across_periods_are_the_ones_computed_afresh(arm3: Arm) -> None:
    """The window slides one row a period and keeps the states of the rows it shares; the commands
    are those of a controller that computes every row's state each period, bit for bit."""
    from fjmpc_lab.engine.arm_reference import make_arm_reference

    warm, cold = arm_controller("mpc-full", arm3), arm_controller("mpc-full", arm3)
    ref = make_arm_reference("chirp", 3, amplitude=0.02)
    x, Ts = np.zeros(12), arm3.params.Ts
    for k in range(300):
        y, r = _measure(arm3, x), ref.window(k * Ts, warm.preview + 1, Ts)
        cold._last = None
        a, b = warm.compute(y, r), cold.compute(y, r)
        np.testing.assert_array_equal(a.tau_m, b.tau_m)
        x = arm3.step(x, arm3.clip(a.tau_m))
    assert np.abs(x[:3]).max() > 1e-3  # it moved


def test_the_observers_momentum_terms_are_the_links_momentum_rate(arm3: Arm) -> None:
    """ṗ = d(M q̇)/dt = τ + τ_ext + Cᵀq̇ − g: with Ṁ = C + Cᵀ, Cᵀq̇ = Ṁq̇ − Cq̇. Ṁq̇ from a central
    difference of M along q̇, Cq̇ = bias − g from ``Arm`` (RNEA), against ``momentum_terms``."""
    from fjmpc_lab.engine.arm_control.rigid import RigidBody

    links = RigidBody(arm3.params.urdf)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, dq = rng.uniform(-1.5, 1.5, 3), rng.uniform(-3.0, 3.0, 3)
        M, h = links.momentum_terms(q, dq)
        np.testing.assert_allclose(M, arm3.mass_matrix(q), atol=1e-12)
        eps = 1e-6
        dM = (arm3.mass_matrix(q + eps * dq) - arm3.mass_matrix(q - eps * dq)) / (2 * eps)
        g = arm3.gravity(q)
        want = dM @ dq - (arm3.bias(q, dq) - g) - g
        np.testing.assert_allclose(h, want, atol=1e-7)
        assert np.abs(dM @ dq).max() > 0.01  # the configuration's rate of M is there to be seen
