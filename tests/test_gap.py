"""The hardware gap's new effects against physics, and the fitted preset against its stored fit.

- the bending link (``engine/flexlink``): against scipy's DOP853, its energy without friction,
  its mode at the frequency asked for, and the rigid link as f_s → ∞;
- the torque sensor's bandwidth: a first-order step response sampled at the period;
- q from the motor side: q = θ − τ/K̂ is the true q when K̂ is the plant's K, and errs by
  τ(1/K − 1/K̂) when it is not;
- batches refuse the single-run effects in one line naming the setting;
- the fitted preset reproduces the errors stored with it, and its residuals are what it says.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjmpc_lab.engine import flexlink
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.plant import Plant
from fjmpc_lab.engine.realism import REALISM, Realism, make_realism
from fjmpc_lab.engine.sensors import Sensors
from fjmpc_lab.errors import ParameterError

P = JointParams()


def _torque(k: int) -> float:
    return 30.0 * math.sin(2.0 * math.pi * 3.0 * k * P.Ts)


def _dop853(link: flexlink.FlexLink, coulomb: float, s0: list[float], periods: int) -> np.ndarray:
    def rhs(t: float, s: np.ndarray) -> list[float]:
        q, dq, th, dth, qt, dqt = s
        u = _torque(math.floor(t / P.Ts + 1e-9))
        spring = link.k_s * (qt - q) + link.d_s * (dqt - dq)
        tau = P.K * (th - q)
        fric = P.d_theta * dth + coulomb * math.tanh(dth / 0.01)
        return [dq, (tau - P.d_q * dq + spring) / link.M_h, dth, (u - tau - fric) / P.B, dqt, (1.0 - spring) / link.M_t]

    s = np.array(s0, dtype=float)
    for k in range(periods):  # period by period: the held torque jumps at each
        sol = solve_ivp(rhs, (k * P.Ts, (k + 1) * P.Ts), s, method="DOP853", rtol=1e-12, atol=1e-14)
        s = sol.y[:, -1]
    return s


@pytest.mark.parametrize("coulomb", [0.0, 2.0])
def test_the_bending_link_agrees_with_dop853(coulomb: float) -> None:
    plant = Plant(P, coulomb=coulomb, link=(15.0, 0.5, 0.02))
    assert plant.link is not None
    x: tuple[float, ...] = (0.0, 0.0, 0.05, 0.0)
    for k in range(300):
        x = plant.step(x, _torque(k), 1.0)
    ref = _dop853(plant.link, coulomb, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 300)
    assert plant.tip is not None
    assert np.max(np.abs(np.array([*x, *plant.tip]) - ref)) < 1e-8


def test_the_bending_link_keeps_its_energy_without_friction() -> None:
    plant = Plant(P, link=(20.0, 0.4, 0.0))  # no damping anywhere
    assert plant.link is not None
    joint = (P.K, P.B, P.d_q, P.d_theta, P.mgl)
    x: tuple[float, ...] = (0.02, 0.0, 0.08, 0.0)
    plant.tip = (-0.03, 0.5)
    e0 = flexlink.energy(plant.link, joint, x, plant.tip)
    for _ in range(2000):
        x = plant.step(x, 0.0, 0.0)
    assert abs(flexlink.energy(plant.link, joint, x, plant.tip) - e0) < 1e-8 * e0


def test_the_mode_rings_at_f_s_with_the_hub_and_motor_held() -> None:
    # the hub all but held (2000 times the load's inertia) and the load deflected: it rings at f_s
    f_s = 12.0
    link = flexlink.FlexLink(1.0, f_s, 0.5, 0.0)
    assert math.isclose(math.sqrt(link.k_s / link.M_t) / (2.0 * math.pi), f_s, rel_tol=1e-12)
    heavy = JointParams(M=1000.0)
    plant = Plant(heavy, link=(f_s, 0.5e-3, 0.0))  # a load of 0.5 kg·m² on a hub of 999.5 kg·m²
    assert plant.link is not None and math.isclose(plant.link.M_t, 0.5, rel_tol=1e-9)
    x: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    plant.tip = (0.01, 0.0)
    qt = []
    for _ in range(1000):
        x = plant.step(x, 0.0, 0.0)
        qt.append(plant.tip[0])
    crossings = np.flatnonzero(np.diff(np.sign(qt)) != 0)
    period = 2.0 * np.mean(np.diff(crossings)) * P.Ts
    assert abs(1.0 / period - f_s) < 0.02 * f_s


def test_a_stiff_link_is_the_rigid_joint() -> None:
    rigid, bent = Plant(P, coulomb=2.0), Plant(P, coulomb=2.0, link=(2000.0, 0.5, 0.7))
    x = y = (0.0, 0.0, 0.05, 0.0)
    for k in range(500):
        x, y = rigid.step(x, _torque(k), 0.5), bent.step(y, _torque(k), 0.5)
    assert np.max(np.abs(np.array(x) - np.array(y))) < 1e-5


def test_the_torque_sensor_low_pass_is_a_sampled_first_order_lag() -> None:
    f_tau = 50.0
    re = Realism(tau_cutoff=f_tau)
    s = Sensors(re, P.K, P.Ts, (0.0, 0.0, 0.0, 0.0))
    x = (0.0, 0.0, 0.1, 0.0)  # τ steps to 36.2 N·m
    taus = [s.measure(x, 0.0)[4] for _ in range(40)]
    b = math.exp(-2.0 * math.pi * f_tau * P.Ts)
    expect = [P.K * 0.1 * (1.0 - b ** (k + 1)) for k in range(40)]
    assert np.allclose(taus, expect, rtol=0, atol=1e-12)


def test_q_from_the_motor_side() -> None:
    x = (0.1, 0.5, 0.3, 0.7)
    exact = Sensors(Realism(q_from="torque"), P.K, P.Ts, x, K_model=P.K).measure(x, 0.0)
    assert math.isclose(exact[0], 0.1, abs_tol=1e-15) and math.isclose(exact[1], 0.5, abs_tol=1e-13)
    K_hat = 362.0
    off = Sensors(Realism(q_from="torque"), 344.0, P.Ts, x, K_model=K_hat).measure(x, 0.0)
    tau = 344.0 * (0.3 - 0.1)
    assert math.isclose(off[0], 0.3 - tau / K_hat, rel_tol=1e-14)
    assert math.isclose(off[0] - 0.1, tau * (1.0 / 344.0 - 1.0 / K_hat), rel_tol=1e-9)


@pytest.mark.parametrize(
    ("setting", "value"),
    [("plant.link_mode", 20.0), ("sensor.tau_cutoff", 200.0), ("sensor.q_from", "torque")],
)
def test_batches_refuse_the_single_run_effects_in_one_line(setting: str, value: object) -> None:
    from fjmpc_lab.runs.batch import simulate_batch

    re = make_realism("hardware", {setting: value, "impact": "pulse"})
    with pytest.raises(ParameterError) as e:
        simulate_batch("mpc-fast", "step", realisms=[re, re], duration=0.01)
    assert setting in str(e.value) and "\n" not in str(e.value)


def test_the_link_mode_refuses_the_pendulum_collision_in_one_line() -> None:
    with pytest.raises(ParameterError, match="plant.link_mode"):
        make_realism("hardware", {"plant.link_mode": 20.0})  # the preset's impact is the collision


def test_the_fitted_preset_is_the_stored_fit() -> None:
    from fjmpc_lab.analysis import gap

    stored = gap.load_fitted()
    assert REALISM["fitted"] == {**REALISM["hardware"], **stored["settings"]}
    for name, (lo, hi, _) in stored["ranges"].items():  # within the argued ranges
        assert lo - 1e-9 <= stored["settings"][name] <= hi + 1e-9, name
    errors = gap.chirp_errors("fitted", {})
    for c, (pos, vel) in stored["fitted"].items():
        assert math.isclose(errors[c][0], pos, rel_tol=1e-5), c
        assert math.isclose(errors[c][1], vel, rel_tol=1e-5), c
    res = gap.residuals(errors)
    assert math.isclose(float(np.sqrt(np.mean(res**2))), stored["cost_rms_log"], abs_tol=1e-4)
    for i, c in enumerate(gap.FIVE):
        assert math.isclose(res[i], stored["residuals_log"]["position"][c], abs_tol=1e-4)
        assert math.isclose(res[5 + i], math.log(errors[c][1] / gap.PAPER[c][1]), rel_tol=1e-12)
