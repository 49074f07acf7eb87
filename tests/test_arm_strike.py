"""The pendulum strike on the arm's last link (``engine.arm_strike``) against physics and the single joint's.

The lever w = J(q)ᵀn against finite differences of the point; the impulse a free arm receives
against the two-body formula (and the restitution it implies); the per-period mean keeping the
impulse exact; on a constant diagonal M and on the one-link arm, the single joint's
``PendulumImpact`` where the geometry makes them the same; the runner's strike equal with and
without MPC-fast's flat C path."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from test_arm_control import _uncoupled_urdf  # noqa: E402 (the constant diagonal M fixture)

from fjmpc_lab.engine.arm import Arm, ArmParams, robot  # noqa: E402
from fjmpc_lab.engine.arm_strike import ArmStrike  # noqa: E402
from fjmpc_lab.engine.disturbances import PendulumImpact  # noqa: E402
from fjmpc_lab.engine.params import JointParams  # noqa: E402
from fjmpc_lab.engine.plant import Plant  # noqa: E402
from fjmpc_lab.errors import ParameterError  # noqa: E402
from fjmpc_lab.runs.arm_run import ArmRunner, equilibrium, simulate_arm  # noqa: E402


@pytest.fixture(scope="module")
def arm3() -> Arm:
    return Arm(robot("arm-3"))


@pytest.mark.parametrize("q", [np.zeros(3), np.array([0.3, -0.5, 0.8]), np.array([-1.2, 0.9, -0.4])])
def test_the_lever_is_the_points_jacobian_along_the_links_normal(arm3: Arm, q: np.ndarray) -> None:
    s = ArmStrike().on(arm3)
    P, n = s.point(q)
    assert s.r == pytest.approx(0.15)  # arm-3's hand: the strike at its far end
    # n: unit, in the arm's plane (⟂ the axes y), ⟂ the last link
    P0, _ = ArmStrike(point=0.05).on(arm3).point(q)
    d = (P - P0) / np.linalg.norm(P - P0)
    assert abs(np.linalg.norm(n) - 1.0) < 1e-12 and abs(n[1]) < 1e-12 and abs(n @ d) < 1e-12
    eps, fd = 1e-6, []
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = eps
        fd.append(n @ (s.point(q + dq)[0] - s.point(q - dq)[0]) / (2 * eps))
    np.testing.assert_allclose(s.lever(q), fd, atol=1e-9)
    assert s.lever(q)[2] == pytest.approx(0.15, abs=1e-12)  # the last joint's lever: r


def test_hanging_the_bob_moves_along_minus_x_and_turns_the_last_joint_positive(arm3: Arm) -> None:
    s = ArmStrike().on(arm3)
    P, n = s.point(np.zeros(3))
    np.testing.assert_allclose(P, [0.0, 0.0, -0.9], atol=1e-12)
    np.testing.assert_allclose(n, [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.lever(np.zeros(3)), [0.9, 0.5, 0.15], atol=1e-12)


@pytest.mark.parametrize(("t_impact", "contact"), [(0.5, 0.01), (0.3004, 0.0037), (0.0102, 0.02)])
def test_the_per_period_mean_keeps_the_impulse_exact(t_impact: float, contact: float) -> None:
    s = ArmStrike(PendulumImpact(t_impact=t_impact, contact=contact))
    Ts = 1e-3
    k0, k1 = s.periods(Ts)
    t = Ts * np.arange(0, k1 + 5)
    F = s.mean_force(t, Ts, 0.7)
    assert F.sum() * Ts == pytest.approx(0.7, rel=1e-13)
    on = np.nonzero(F)[0]
    assert k0 <= on[0] and on[-1] < k1  # every period of the pulse in the strike's window
    assert np.abs(F).max() <= 0.7 * math.pi / (2 * contact) * (1 + 1e-12)  # never above the half-sine's peak


def test_a_free_arm_receives_the_two_body_impulse_and_its_restitution() -> None:
    """arm-3 with soft springs (K = 0.01 N·m/rad: free over the contact, gravity still held at the
    start): the point's normal velocity jumps by P/m_eff, and the bob's and the point's velocities
    after it give back the restitution e."""
    base = robot("arm-3")
    arm = Arm(ArmParams(base.urdf, K=(0.01,) * 3, B=base.B, tau_max=base.tau_max))
    p = PendulumImpact(t_impact=0.02, contact=0.01, restitution=0.5)
    s = ArmStrike(p).on(arm)
    q0 = np.array([0.2, -0.3, 0.4])
    x = equilibrium(arm, q0)
    tau_m = arm.gravity(q0)  # (held: the motors keep the springs' torque)
    Ts = arm.params.Ts
    for k in range(30):  # to the end of the contact, t = 0.03 s
        x = arm.step(x, tau_m, s.tau_ext(x, k * Ts, Ts))
    m_eff = s.effective_mass(arm, q0)
    assert s.m_eff == pytest.approx(m_eff, rel=1e-12) and np.allclose(s.q_strike, q0, atol=1e-6)
    v_p = math.sqrt(2 * 9.81 * p.l_p * (1 - math.cos(p.release_angle)))
    P = (1 + p.restitution) * p.m_p * m_eff / (p.m_p + m_eff) * v_p
    assert s.P == pytest.approx(P, rel=1e-12)
    w = s.lever(q0)
    # ∫τ_ext dt, projected on the lever: P (the lever moves little over the contact)
    assert w @ s.received / (w @ w) == pytest.approx(P, rel=5e-3)
    # the point's normal velocity after the contact, P/m_eff (gravity and Coriolis act a little)
    v_point = s.lever(x[:3]) @ x[3:6]
    assert v_point == pytest.approx(P / m_eff, rel=0.01)
    v_bob = v_p - P / p.m_p
    assert (v_point - v_bob) / v_p == pytest.approx(p.restitution, abs=0.01)


def test_on_a_constant_diagonal_M_the_struck_joint_is_the_single_joint_struck(tmp_path) -> None:  # noqa: ANN001
    """The fixture's M = diag(1.0, 0.3), no gravity, no Coriolis; struck at r = l_p on link 2 at
    q = 0, the lever is (0, r): joint 1 gets nothing, joint 2 the single joint's PendulumImpact
    torque per period, and moves as a single joint of M = 0.3 struck by it."""
    params = ArmParams(_uncoupled_urdf(tmp_path), K=(362.0, 150.0), B=(0.598, 0.2), tau_max=(25.0, 6.0))
    arm = Arm(params)
    p = PendulumImpact(l_p=0.4, t_impact=0.0105, contact=0.01)
    s = ArmStrike(p, point=0.4).on(arm)
    np.testing.assert_allclose(s.lever(np.zeros(2)), [0.0, 0.4], atol=1e-15)
    assert s.effective_mass(arm, np.zeros(2)) == pytest.approx(0.3 / 0.4**2, rel=1e-12)
    Ts = params.Ts
    t = Ts * np.arange(30)
    single = p.torque(t, Ts, 0.3)
    # the arm at rest at q = 0: every period's τ_ext is the single joint's
    at_rest = np.array(
        [s.tau_ext(np.zeros(8), tk, Ts) if s.strike.mean_force(tk, Ts, 1.0) else np.zeros(2) for tk in t]
    )
    np.testing.assert_allclose(at_rest[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(at_rest[:, 1], single, rtol=1e-12, atol=1e-12)
    assert s.P * 0.4 == pytest.approx(p.impulse(0.3), rel=1e-12)  # the angular impulse: the single joint's
    # joint 2 of the arm, driven by it, against the single joint (exact ZOH) driven by the single joint's torque
    joint = Plant(JointParams(M=0.3, B=0.2, K=150.0, tau_max=6.0, Ts=Ts))
    xa, xj = np.zeros(8), (0.0, 0.0, 0.0, 0.0)
    for k in range(30):
        xa = arm.step(xa, np.zeros(2), np.array([0.0, single[k]]))
        xj = joint.step(xj, 0.0, float(single[k]))
        np.testing.assert_allclose(xa[[1, 3, 5, 7]], xj, atol=1e-9)
    np.testing.assert_allclose(xa[[0, 2, 4, 6]], 0.0, atol=1e-15)
    assert abs(xj[1]) > 0.1  # it was struck


def test_on_the_one_link_arm_struck_at_l_p_the_strike_is_the_single_joints_pendulum_impact() -> None:
    """One link: the point's velocity is always ⟂ the link, so w = r at every q and m_eff = M/r²;
    struck at r = l_p, τ_ext per period is ``PendulumImpact.torque`` of the link's inertia, however it moves."""
    p = PendulumImpact(t_impact=0.3, contact=0.01)
    run = ArmRunner("arm-1", "motor-pd", disturbance=ArmStrike(p, point=p.l_p), fast=False)
    run.step(500)
    tr = run.trajectory()
    M = float(run.arm.mass_matrix(np.zeros(1))[0, 0])
    want = p.torque(tr.column("t"), run.Ts, M)
    np.testing.assert_allclose(tr.column("tau_ext_1"), want, rtol=1e-12, atol=1e-12)
    assert run.strike is not None and run.strike.P * p.l_p == pytest.approx(p.impulse(M), rel=1e-12)
    assert np.abs(tr.column("dq_1")).max() > 0.05  # the link was struck and moved


@pytest.mark.parametrize("reference", ["hold", "septic"])
def test_mpc_fast_with_a_strike_is_the_same_run_with_and_without_its_flat_c_path(reference: str) -> None:
    strike = ArmStrike(PendulumImpact(t_impact=0.3004))
    flat = ArmRunner("arm-3", "mpc-fast", disturbance=strike)
    loop = ArmRunner("arm-3", "mpc-fast", disturbance=strike, flat=False)
    for r in (flat, loop):
        if reference != "septic":
            from fjmpc_lab.engine.arm_reference import make_arm_reference

            r.reference = make_arm_reference(reference, 3, arm=r.arm)
            r.reset()
        r.step(700)
    assert flat.flat_periods > 600 and loop.flat_periods == 0  # the C path ran outside the strike
    a, b = flat.trajectory(), loop.trajectory()
    keep = [i for i, c in enumerate(a.names) if c != "qp_solve_s"]
    np.testing.assert_allclose(a.data[:, keep], b.data[:, keep], rtol=0, atol=1e-12)
    ext = a.joint("tau_ext")
    on = np.nonzero(ext.any(axis=1))[0]
    assert on[0] == 300 and on[-1] == 310  # the pulse's 11 periods (it starts 0.4 ms into period 300)
    assert (ext[on, 2] > 0).all()  # it turns the wrist positive
    # against the run without a strike: the same up to the strike, then the arm is struck
    calm = simulate_arm("arm-3", "mpc-fast", reference, duration=0.7)
    np.testing.assert_array_equal(a.data[:300, keep], calm.data[:300, keep])
    assert np.abs(a.joint("q")[350:, 2] - calm.joint("q")[350:, 2]).max() > 1e-3


def test_the_strike_is_fixed_anew_on_reset_and_one_after_the_run_does_nothing() -> None:
    run = ArmRunner("arm-2", "sp", disturbance=ArmStrike(PendulumImpact(t_impact=0.05)))
    run.step(100)
    first = run.trajectory().data.copy()
    P = run.strike.P
    run.reset()
    assert run.strike is None
    run.step(100)
    np.testing.assert_array_equal(run.trajectory().data[:, :-2], first[:, :-2])
    assert run.strike.P == P
    late = ArmRunner("arm-2", "sp", disturbance=ArmStrike(PendulumImpact(t_impact=5.0)))
    late.step(100)
    assert late.strike.P is None and not late.trajectory().joint("tau_ext").any()


def test_bad_strikes_are_refused_in_one_line() -> None:
    for make, name in (
        (lambda: ArmStrike(point=-0.1), "point"),
        (lambda: ArmStrike(point=float("nan")), "point"),
        (lambda: ArmStrike(PendulumImpact(m_p=-1.0)), "m_p"),
        (lambda: ArmRunner("arm-2", "sp", disturbance=PendulumImpact()), "disturbance"),
        (lambda: ArmRunner("arm-3", "sp", disturbance=ArmStrike(point=0.16)), "point"),  # its last link is 0.15 m
    ):
        with pytest.raises(ParameterError) as info:
            make()
        assert info.value.name == name and "\n" not in str(info.value)


# ---- the pendulum as a body (form="collision") -------------------------------------------------


def _collide(arm: Arm, p: PendulumImpact, steps: int, substeps: int = 40):  # noqa: ANN202
    """The pendulum against arm-3 hanging at rest, motors off (τ_m = 0), from t = 0."""
    c = ArmStrike(p, form="collision").on(arm)
    c.substeps = substeps
    x = np.zeros(4 * arm.n)
    Ts = arm.params.Ts
    energies, torques = [], []
    for k in range(steps):
        energies.append((c.phase, c.energy(arm, x)))
        x, e = c.step(x, np.zeros(arm.n), k * Ts, Ts)
        torques.append(np.zeros(arm.n) if e is None else e)
    energies.append((c.phase, c.energy(arm, x)))
    return c, x, np.array(torques), energies


def test_an_elastic_strike_on_the_arm_conserves_the_energy_of_arm_and_pendulum(arm3: Arm) -> None:
    """e = 1, motors off, no friction: the energy at release is the pendulum's, and after it is caught
    the same (arm and pendulum), to the RK4's accuracy over the stiff contact."""
    from fjmpc_lab.engine.arm_strike import CAUGHT, SWING

    p = PendulumImpact(restitution=1.0, t_impact=0.0)  # released at once: it meets the link after its swing time
    c, x, torques, energies = _collide(arm3, p, 800)
    assert c.phase == CAUGHT and c.k_caught is not None
    released = next(E for phase, E in energies if phase == SWING)
    rest = arm3.energy(np.zeros(12))  # (the links' potential energy hanging)
    assert released - rest == pytest.approx(p.energy, rel=1e-12)
    assert energies[-1][1] - rest == pytest.approx(released - rest, rel=1e-7)
    assert torques[:, 2].max() > 5.0 and np.abs(x[3:6]).max() > 0.5  # a real strike
    np.testing.assert_allclose(c.normal, [-1.0, 0.0, 0.0], atol=1e-12)  # the bob along −x, as the pulse's n


def test_the_arms_collision_matches_dop853(arm3: Arm) -> None:
    """The same coupled equations (e = 1: F = k·δ^1.5) by scipy's DOP853 at tight tolerances, from
    release to the period the bob leaves the link (then it is caught; DOP853's would strike again)."""
    from scipy.integrate import solve_ivp

    p = PendulumImpact(restitution=1.0, t_impact=0.0)
    c, _, _, _ = _collide(arm3, p, 500)
    steps = c.k_caught
    assert steps is not None and c._touched
    c, x, _, _ = _collide(arm3, p, steps)
    ref = ArmStrike(p, form="collision").on(arm3)
    ref.release(np.zeros(3))
    n = 3

    def f(t: float, s: np.ndarray) -> np.ndarray:
        return ref.derivative(arm3, s, np.zeros(n))[0]

    s0 = np.concatenate((np.zeros(4 * n), [p.release_angle, 0.0]))
    sol = solve_ivp(f, (0.0, steps * 1e-3), s0, method="DOP853", rtol=1e-11, atol=1e-12, max_step=2e-4)
    end = sol.y[:, -1]
    np.testing.assert_allclose(x, end[: 4 * n], rtol=1e-7, atol=1e-9)
    assert c.phi == pytest.approx(end[4 * n], abs=1e-8)


def test_a_lossy_collision_on_a_free_arm_hands_over_about_the_pulses_impulse() -> None:
    """Soft springs (free over the contact), e = 0.5: the body's linear impulse along n is near the
    pulse's (1 + e)·m_p·m_eff/(m_p + m_eff)·v_p."""
    base = robot("arm-3")
    arm = Arm(ArmParams(base.urdf, K=(0.01,) * 3, B=base.B, tau_max=base.tau_max))
    p = PendulumImpact(restitution=0.5, t_impact=0.0)
    c, _, torques, energies = _collide(arm, p, int(p.swing_time / 1e-3) + 40)
    pulse = ArmStrike(p).impulse(c.effective_mass(arm, np.zeros(3)))
    assert c.P == pytest.approx(pulse, rel=0.03)
    w = c.lever(np.zeros(3))
    assert w @ c.received / (w @ w) == pytest.approx(c.P, rel=0.01)
    assert energies[-1][1] - arm.energy(np.zeros(12)) < 0.9 * p.energy  # the contact took energy


def test_mpc_fast_with_the_pendulum_a_body_is_the_same_run_with_and_without_its_flat_c_path() -> None:
    strike = ArmStrike(PendulumImpact(t_impact=0.8), form="collision")
    flat = ArmRunner("arm-3", "mpc-fast", disturbance=strike)
    loop = ArmRunner("arm-3", "mpc-fast", disturbance=strike, flat=False)
    flat.step(1100)
    loop.step(1100)
    a, b = flat.trajectory(), loop.trajectory()
    keep = [i for i, c in enumerate(a.names) if c != "qp_solve_s"]
    np.testing.assert_allclose(a.data[:, keep], b.data[:, keep], rtol=0, atol=1e-12)
    assert flat.strike.k_caught is not None and flat.flat_periods > 1100 - flat.strike.k_caught - 5
    assert flat.flat_periods >= 1100 - flat.strike.k_caught - 1 and np.abs(a.joint("tau_ext")).max() > 5.0
