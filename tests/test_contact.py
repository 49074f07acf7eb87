"""The pendulum as a body striking the link through a Hunt–Crossley contact."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjmpc_lab import JointParams, PendulumImpact, simulate
from fjmpc_lab.engine.contact import CAUGHT, HOLD, SWING, Collision
from fjmpc_lab.engine.disturbances import G
from fjmpc_lab.engine.plant import Plant
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.errors import ParameterError

COLLISION = Realism(impact="collision")


def _strike(impact: PendulumImpact, substeps: int = 20, steps: int = 800) -> tuple[Collision, list[float], list]:
    """The pendulum against the free joint (τ_m = 0), from t = 0; the mean contact torques and states."""
    plant = Plant(JointParams())
    c = Collision(impact, plant, substeps=substeps)
    x: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    torques, states = [], []
    for k in range(steps):
        states.append((c.phase, c.energy(x)))
        x, e = c.step(x, 0.0, k * plant.params.Ts)
        torques.append(e)
    states.append((c.phase, c.energy(x)))
    return c, torques, states


@pytest.mark.parametrize("phi0", [1.2, 3.0])  # 3 rad: the largest release angle (specs)
def test_the_swing_time_is_the_pendulums_quarter_period(phi0: float) -> None:
    """K(sin²(φ₀/2))/√(g/l) against integrating φ̈ = −(g/l) sin φ from rest at φ₀ to φ = 0."""
    p = PendulumImpact(release_angle=phi0, l_p=0.7)
    hit = solve_ivp(
        lambda t, s: [s[1], -G / p.l_p * math.sin(s[0])],
        (0, 5),
        [p.release_angle, 0.0],
        events=lambda t, s: s[0],
        rtol=1e-12,
        atol=1e-12,
    )
    assert p.swing_time == pytest.approx(hit.t_events[0][0], rel=1e-9)


@pytest.mark.parametrize("phi0", [math.pi, math.pi - 1e-9, 3.0001, -0.1, math.nan])
def test_a_release_angle_without_a_finite_swing_is_refused_in_one_line(phi0: float) -> None:
    """Upright (φ₀ = π) the pendulum never swings: its swing time would be infinite."""
    one_line = r"^parameter 'release_angle' must be a number in \[0, 3\] rad, got [^\n]*$"
    with pytest.raises(ParameterError, match=one_line):
        PendulumImpact(release_angle=phi0)


def test_a_pendulum_released_at_a_step_goes_at_that_step() -> None:
    """released_at(t) puts t_impact one swing time after t; the body goes at t, not a step later."""
    plant = Plant(JointParams())
    for k in range(1, 3000, 7):
        t = k * plant.params.Ts
        c = Collision(PendulumImpact().released_at(t), plant)
        c.step((0.0,) * 4, 0.0, t - plant.params.Ts)
        assert c.phase == HOLD
        c.step((0.0,) * 4, 0.0, t)
        assert c.phase == SWING, t


def test_an_elastic_strike_conserves_the_energy_of_joint_and_pendulum() -> None:
    """e = 1, motor torque 0, no friction: energy before the contact = energy after (it is caught)."""
    c, torques, states = _strike(PendulumImpact(restitution=1.0))
    before = [E for phase, E in states if phase == SWING and max(torques[: len(states)]) >= 0]
    assert c.phase == CAUGHT and states[0][0] == HOLD
    released = next(E for phase, E in states if phase == SWING)
    after = states[-1][1]
    assert released == pytest.approx(PendulumImpact().energy, rel=1e-12)  # the link at rest, φ = φ₀
    assert after == pytest.approx(released, rel=1e-7)
    assert max(torques) > 50.0 and before  # a real strike, not a miss


def test_a_lossy_strike_loses_energy_and_hands_over_about_the_pulses_impulse() -> None:
    """e = 0.5: energy is lost in the contact; the angular impulse is near (1 + e)·J_p·M/(J_p + M)·ω_p."""
    p = PendulumImpact(restitution=0.5)
    c, torques, states = _strike(p)
    assert states[-1][1] < 0.9 * p.energy
    impulse = sum(torques) * 1e-3
    assert impulse == pytest.approx(p.impulse(1.0), rel=0.05)  # the link is not quite free: its spring


@pytest.mark.parametrize("restitution", [1.0, 0.5])
def test_the_contact_converges_with_its_sub_steps(restitution: float) -> None:
    """20 sub-steps per period against 80: peak and impulse of the contact torque agree to 1e-4."""
    p = PendulumImpact(restitution=restitution)
    _, coarse, _ = _strike(p, substeps=20)
    _, fine, _ = _strike(p, substeps=80)
    assert max(coarse) == pytest.approx(max(fine), rel=1e-4)
    assert sum(coarse) == pytest.approx(sum(fine), rel=1e-4)


def test_the_strike_comes_at_t_impact_when_the_link_waits_at_zero() -> None:
    _, torques, _ = _strike(PendulumImpact(t_impact=0.5))
    first = int(np.flatnonzero(np.array(torques) > 0.0)[0])
    assert first in (499, 500)  # the step [t_k, t_k + Ts) in which δ turns positive


def test_two_controllers_feel_different_forces_from_the_same_released_energy() -> None:
    """The same pendulum, the same energy; the contact torque depends on how the controlled link gives way."""
    impact = PendulumImpact(contact_stiffness=2e4)  # a softer pad: a longer contact the controllers shape
    runs = {c: simulate(c, "hold", disturbance=impact, realism=COLLISION) for c in ("motor-pd", "mpc-fast")}
    a, b = (runs[c].tau_ext for c in runs)
    assert abs(a.sum() - b.sum()) * 1e-3 > 5e-3  # N·m·s: impulses 1 % apart (0.779 and 0.789)
    assert np.max(np.abs(a - b)) > 0.1  # N·m: different force histories
    pulse = [simulate(c, "hold", disturbance=impact).tau_ext for c in runs]
    assert np.array_equal(*pulse)  # the prescribed pulse is the same for both, by construction


def test_the_collision_runs_through_the_simulation_and_logs_its_torque() -> None:
    tr = simulate("sp", "hold", disturbance=PendulumImpact(), realism=COLLISION)
    pulse = simulate("sp", "hold", disturbance=PendulumImpact())
    assert tr.stop is None and tr.tau_ext[:450].max() == 0.0
    assert np.sum(tr.tau_ext) * 1e-3 == pytest.approx(np.sum(pulse.tau_ext) * 1e-3, rel=0.05)
    assert np.max(np.abs(tr.q - pulse.q)) > 1e-4  # not the prescribed pulse
