"""The five controllers against the paper's qualitative findings and against physics."""

import numpy as np
import pytest

from fjmpc_lab import PRESETS, Gains, JointParams, PendulumImpact, make_controller, simulate
from fjmpc_lab.engine.controllers.singular_perturbation import (
    SPLaw,
    desired_torque,
    quasi_steady_torque,
    sp_gains,
    torque_loop,
)
from fjmpc_lab.runs.compare import run_comparison

ALL = list(PRESETS)


@pytest.fixture(scope="module")
def chirp_runs():
    return run_comparison("chirp")


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("reference", ["step", "septic", "chirp", "impact"])
def test_presets_finish_every_experiment(name, reference, chirp_runs):
    """Each Table I preset finishes step, septic, chirp and impact runs, except SP's chirp (safety stop)."""
    if reference == "chirp":
        tr = chirp_runs[name]
    elif reference == "impact":
        tr = simulate(name, "hold", disturbance=PendulumImpact())
    else:
        tr = simulate(name, reference)
    if name == "sp" and reference == "chirp":
        assert tr.stop is not None  # the paper's hardware run ended in a safety stop too
        return
    assert tr.stop is None, tr.stop
    assert np.all(np.isfinite(tr.q)) and np.max(np.abs(tr.q - tr.q_d)) < 0.5


def test_sp_command_exceeds_the_limit_on_the_chirp(chirp_runs):
    """The classical SP law asks for more than ±τ_max as the chirp frequency rises (Fig. 8)."""
    tr = chirp_runs["sp"]
    assert tr.metrics["max_abs_tau_m_cmd"] > 1.5 * tr.joint.tau_max
    assert tr.metrics["clipped_fraction"] > 0.05


def test_mpc_fast_tracks_the_chirp_better_than_motor_pd_and_sp(chirp_runs):
    """Table II's ranking: MPC-fast has lower position and velocity RMSE than SP and motor-PD."""
    m = {k: v.metrics for k, v in chirp_runs.items()}
    for other in ("sp", "motor-pd"):
        assert m["mpc-fast"]["pos_rmse"] < m[other]["pos_rmse"]
        assert m["mpc-fast"]["vel_rmse"] < m[other]["vel_rmse"]
    assert m["sp"]["pos_rmse"] < m["motor-pd"]["pos_rmse"]


def test_motor_pd_overshoots_the_step():
    """Motor-PD ignores the flexibility and overshoots a step (Fig. 6); MPC-fast does not."""
    assert simulate("motor-pd", "step").metrics["overshoot_pct"] > 10
    assert simulate("mpc-fast", "step").metrics["overshoot_pct"] < 1


@pytest.mark.parametrize("name", ALL)
def test_components_add_up_to_the_command(name):
    """τ_m,slow + τ_m,fast is the total command for every controller."""
    tr = simulate(name, "septic")
    np.testing.assert_allclose(tr.tau_m_slow + tr.tau_m_fast, tr.tau_m_cmd, rtol=1e-12, atol=1e-9)


def test_mpc_fast_splits_slow_positioning_from_fast_damping():
    """On the septic, the slow component carries the motion and the fast one stays small (Fig. 7)."""
    tr = simulate("mpc-fast", "septic")
    assert np.max(np.abs(tr.tau_m_slow)) > 3 * np.max(np.abs(tr.tau_m_fast)) > 0


def test_sp_shapes_the_apparent_motor_inertia():
    """With a stiff joint the SP loop behaves like the rigid body (9) with inertia M + B/γ_rf."""
    joint = JointParams(K=1e5)
    gains = PRESETS["sp"]
    law = SPLaw(joint, gains)
    assert law.B_d == pytest.approx(0.598 / 2.0)
    tr = simulate(make_controller("sp", joint, gains), "septic")
    # the ideal slow loop tracks the septic (q̈_d fed forward) with a tiny error
    assert tr.metrics["pos_rmse"] < 1e-4


@pytest.mark.parametrize("name", ALL)
def test_step_responses_converge(name):
    """Every preset settles on a 0.26 rad step."""
    tr = simulate(name, "step", duration=8.0)
    assert abs(tr.q[-1] - 0.26) < 2e-3
    assert abs(tr.dq[-1]) < 2e-2


def test_impact_energy_reaches_the_link():
    """The pendulum's impulse gives the link about its free-link speed H/M right after contact."""
    d = PendulumImpact()
    tr = simulate("motor-pd", "hold", disturbance=d)
    peak = np.max(np.abs(tr.dq))
    H = d.impulse(1.0)
    assert 0.5 * H < peak < 1.05 * H


def test_the_sp_law_is_one_function_on_floats_and_arrays():
    """The law's functions on arrays give, entry by entry, exactly what they give on floats."""
    rng = np.random.default_rng(4)
    K, gamma, omega = rng.uniform(50, 5000, 20), rng.uniform(1, 8, 20), rng.uniform(5, 30, 20)
    sig = [rng.normal(size=20) for _ in range(8)]  # g, q, q̇, q_d, q̇_d, q̈_d, τ, τ̇
    batch = sp_gains(1.0, 0.598, K, gamma, omega, 1.0, 0.7)
    td = desired_torque(*sig[:6], batch.inertia, batch.K_q, batch.D_q)
    ts = quasi_steady_torque(td, sig[0], 1.0, batch.B_d, batch.inertia)
    slow, fast = torque_loop(td, ts, sig[6], sig[7], batch.gamma, batch.K_T, batch.eps_K_S)
    for i in range(20):
        gains = Gains(omega_n=float(omega[i]), zeta=1.0, gamma_rf=float(gamma[i]), zeta_f=0.7)
        law = SPLaw(JointParams(K=float(K[i])), gains)
        one = sp_gains(1.0, 0.598, float(K[i]), float(gamma[i]), float(omega[i]), 1.0, 0.7)
        assert [float(v[i]) for v in batch] == list(one) and law.omega_f == one.omega_f
        s = [float(v[i]) for v in sig]
        td_i = desired_torque(*s[:6], one.inertia, one.K_q, one.D_q)
        ts_i = quasi_steady_torque(td_i, s[0], 1.0, one.B_d, one.inertia)
        assert (td[i], ts[i]) == (td_i, ts_i)
        assert (slow[i], fast[i]) == torque_loop(td_i, ts_i, s[6], s[7], one.gamma, one.K_T, one.eps_K_S)
