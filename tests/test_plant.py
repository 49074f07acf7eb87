"""The joint model: frequency, energy, discretisation, gravity and the pendulum impulse."""

import math

import control
import numpy as np
import pytest

from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.plant import Plant, continuous_model


def free_run(plant: Plant, x0, n: int) -> np.ndarray:
    xs = [tuple(x0)]
    for _ in range(n):
        xs.append(plant.step(xs[-1], 0.0, 0.0))
    return np.array(xs)


def test_free_joint_oscillates_at_the_analytic_frequency():
    """A deflected free joint vibrates at √(K(1/M + 1/B))."""
    p = JointParams()
    xs = free_run(Plant(p), (0.0, 0.0, 0.01, 0.0), 20_000)
    deflection = xs[:, 2] - xs[:, 0]
    # upward zero crossings, interpolated, over 20 s
    s = np.sign(deflection)
    idx = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
    frac = deflection[idx] / (deflection[idx] - deflection[idx + 1])
    t_cross = (idx + frac) * p.Ts
    period = np.mean(np.diff(t_cross))
    assert 2 * math.pi / period == pytest.approx(p.omega_fast, rel=1e-5)
    assert p.omega_fast == pytest.approx(math.sqrt(362 * (1 + 1 / 0.598)))


def test_energy_is_conserved_without_input_or_friction():
    """The exact discretisation keeps the mechanical energy of the free joint constant."""
    plant = Plant(JointParams())
    xs = free_run(plant, (0.1, -0.5, 0.3, 2.0), 10_000)
    E = plant.energy(xs)
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-9


def test_friction_dissipates_energy():
    """With viscous friction the energy never increases and decays."""
    plant = Plant(JointParams(d_q=2.0, d_theta=1.0))
    E = plant.energy(free_run(plant, (0.1, -0.5, 0.3, 2.0), 5_000))
    assert np.all(np.diff(E) <= 1e-12)
    assert E[-1] < 0.1 * E[0]


def test_discretisation_matches_python_control():
    """A_d, B_d equal python-control's zero-order-hold c2d of the same model."""
    p = JointParams(d_q=0.3, d_theta=0.1)
    A, E = continuous_model(p)
    sysd = control.c2d(control.ss(A, E, np.eye(4), np.zeros((4, 2))), p.Ts, method="zoh")
    plant = Plant(p)
    np.testing.assert_allclose(plant.Ad, sysd.A, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(plant.Bd, sysd.B, rtol=1e-12, atol=1e-14)


def test_motor_torque_accelerates_both_inertias_at_steady_state():
    """A constant motor torque drives the joint's centre of mass at τ_m / (M + B)."""
    p = JointParams(d_q=0.0)
    plant = Plant(p)
    x = (0.0,) * 4
    for _ in range(3000):
        x = plant.step(x, 10.0, 0.0)
    # momentum M q̇ + B θ̇ grows at exactly τ_m (no other external torque)
    assert p.M * x[1] + p.B * x[3] == pytest.approx(10.0 * 3000 * p.Ts, rel=1e-9)


def test_gravity_rk4_conserves_energy():
    """With gravity the RK4 sub-steps keep the energy of the free joint to 1e-7."""
    plant = Plant(JointParams(mgl=20.0))
    E = plant.energy(free_run(plant, (0.5, 0.0, 0.5, 0.0), 3_000))
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-7


def test_pendulum_impact_hands_over_its_impulse():
    """The torque pulse carries the collision impulse exactly, within the contact time."""
    p = JointParams()
    d = PendulumImpact(t_impact=0.1234, contact=0.0105)
    t = np.arange(0, 1.0, p.Ts)
    tau = d.torque(t, p.Ts, p.M)
    assert np.sum(tau) * p.Ts == pytest.approx(d.impulse(p.M), rel=1e-12)
    assert np.all(tau[(t < 0.1234 - p.Ts) | (t > 0.1234 + 0.0105)] == 0)
    # elastic limit: a pendulum of the link's own inertia hands the link its full speed ω_p
    same = PendulumImpact(m_p=1.0, l_p=1.0, restitution=1.0)
    J_p = same.m_p * same.l_p**2  # = 1 kg·m², the link's M below
    omega_p = math.sqrt(2 * same.energy / J_p)
    assert same.impulse(M=J_p) / J_p == pytest.approx(omega_p, rel=1e-12)
