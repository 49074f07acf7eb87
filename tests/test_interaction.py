"""Sec. IV-C, the interaction (issue 22): a known push, a wall, the stiffness the link shows.

Physics checks: the steady state of each controller under a push against its closed form
(SP's torque loop (3) holds τ = τ_d at rest, so the link shows K_q; motor-PD's K_p sits in
series with the joint's K); the wall's stepping against DOP853 and against energy; the
observer's estimate against the push it estimates.
"""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjmpc_lab.analysis import interaction as ia
from fjmpc_lab.engine.controllers import PRESETS, make_controller
from fjmpc_lab.engine.controllers.mpc_fast import MPCFast, MPCFastObserved
from fjmpc_lab.engine.environment import Push, Wall, WallContact
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.plant import Plant
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import make_reference
from fjmpc_lab.engine.scenario import Scenario
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.batch import simulate_controllers
from fjmpc_lab.runs.simulate import Runner, simulate

CASE = {c.label: c for c in ia.CASES}
K_D = 150.0


def test_mpc_fast_with_the_observer_shows_the_stiffness_asked_for() -> None:
    """The issue's bar: within 2 % of K_d on the ideal twin (it is within 1e-3 here)."""
    for K_d in ia.K_DS:
        k = ia.push_stiffness(CASE["MPC-fast, τ_ext observer"], "ideal", K_d)
        assert k == pytest.approx(K_d, rel=0.02)


def test_sp_shows_K_q_and_motor_pd_K_p_in_series_with_the_joint() -> None:
    """SP at rest: τ_m = τ, so (3) gives τ = τ_d and the link yields by τ_push/K_q. Motor-PD at
    rest: τ = K_p(q_d − θ), θ = q + τ/K, so the link shows K_p·K/(K_p + K)."""
    K = JointParams().K
    assert ia.push_stiffness(CASE["SP"], "ideal", K_D) == pytest.approx(K_D, rel=1e-3)
    assert ia.push_stiffness(CASE["motor-PD"], "ideal", K_D) == pytest.approx(K_D * K / (K_D + K), rel=1e-3)


def test_mpc_fast_as_printed_is_softer_than_asked() -> None:
    """With τ_ext left out of (14), MPC-fast regulates the torque the push holds as if it were
    vibration: the link shows less than 60 % of K_d (the finding the README reports)."""
    k = ia.push_stiffness(CASE["MPC-fast, (14) as printed"], "ideal", K_D)
    assert k < 0.6 * K_D


def test_the_observer_estimates_the_push() -> None:
    """r → τ_ext as a first-order lag of 1/K_O: within 1e-6 N·m once the link is at rest
    (while it moves, the Euler sum of the momentum's rate lags by ~1e-3 N·m), and K_O = 0
    builds the plain (stateless) MPC-fast."""
    gains = dataclasses.replace(PRESETS["mpc-fast"], K_O=50.0)
    c = make_controller("mpc-fast", None, gains)
    assert type(c) is MPCFastObserved and not c.stateless
    assert type(make_controller("mpc-fast")) is MPCFast
    run = Runner(c, make_reference("hold"), disturbance=Push(tau_push=7.0, t_push=0.1))
    run.advance(100)
    assert abs(c.r) < 1e-9  # before the push
    run.advance(2000)  # 2 s: 100 time constants, and the link at rest
    assert c.r == pytest.approx(7.0, abs=1e-6)


def test_observed_runs_are_not_shared_in_batches() -> None:
    """A controller with state is one object per run: a batch of two equal runs gives each
    the single run's result."""
    gains = dataclasses.replace(PRESETS["mpc-fast"], K_O=50.0)
    push = Push(tau_push=5.0, t_push=0.2)
    alone = simulate(make_controller("mpc-fast", None, gains), "hold", duration=1.0, disturbance=push)
    res = simulate_controllers(
        [make_controller("mpc-fast", None, gains) for _ in range(2)],
        [make_reference("hold")] * 2,
        [Realism()] * 2,
        duration=1.0,
        disturbance=push,
        keep_logs=True,
    )
    assert res.trajectories is not None
    for tr in res.trajectories:
        np.testing.assert_allclose(tr.q, alone.q, rtol=0, atol=1e-12)


def test_a_push_is_exact_under_the_hold() -> None:
    """The mean torque per period carries the push's impulse exactly, at times off the grid."""
    p = Push(tau_push=3.0, t_push=0.2004, t_release=0.7507)
    t = np.arange(1000) * 1e-3
    assert float(np.sum(p.torque(t, 1e-3, 1.0)) * 1e-3) == pytest.approx(3.0 * (0.7507 - 0.2004), rel=1e-12)


def _free_joint() -> Plant:
    return Plant(JointParams())


def test_the_wall_steps_as_dop853() -> None:
    """Open loop, a constant τ_m drives the link into the wall and it bounces: the stepped state
    after 0.6 s matches DOP853 (rtol 1e-11, steps ≤ 20 µs) within 1e-8 (it is 2.5e-10, about
    DOP853's own error across the force's jumps; without locating them it was 6e-4)."""
    wall = Wall(q_wall=0.05, k_wall=2e4, d_wall=20.0)
    plant = _free_joint()
    contact = WallContact(wall, plant)
    x, tau_m, Ts = (0.0, 0.0, 0.0, 0.0), 20.0, plant.params.Ts
    touched = False
    for k in range(600):
        x, ext = contact.step(x, tau_m, k * Ts)
        touched |= ext != 0.0
    assert touched

    def f(_t: float, y: np.ndarray) -> list[float]:
        return list(plant.derivative(tuple(y), tau_m, wall.torque_at(y[0], y[1])))

    ref = solve_ivp(f, (0.0, 0.6), [0.0, 0.0, 0.0, 0.0], method="DOP853", rtol=1e-11, atol=1e-13, max_step=2e-5)
    np.testing.assert_allclose(x, ref.y[:, -1], rtol=0, atol=1e-8)


def test_an_undamped_wall_keeps_the_energy() -> None:
    """d_wall = 0, no friction, no command: joint plus the wall's spring k·δ²/2 keep their
    energy through a bounce within 1e-8 relative."""
    wall = Wall(q_wall=0.02, k_wall=1e4, d_wall=0.0)
    plant = _free_joint()
    contact = WallContact(wall, plant)

    def energy(x: tuple[float, ...]) -> float:
        delta = max(0.0, x[0] - wall.q_wall)
        return float(plant.energy(np.asarray(x))) + 0.5 * wall.k_wall * delta**2

    x: tuple[float, ...] = (0.0, 1.0, 0.0, 1.0)  # link and motor moving together, spring relaxed
    e0, touched = energy(x), False
    for k in range(300):
        x, ext = contact.step(x, 0.0, k * 1e-3)
        touched |= ext != 0.0
    assert touched and x[1] < 0.0  # it came back off the wall
    assert abs(energy(x) - e0) / e0 < 1e-8


def test_the_wall_holds_a_link_of_stiffness_K_d_in_series() -> None:
    """SP pressed into the wall: the contact torque settles at K_d·k/(K_d + k)·(q_d − q_wall)."""
    for k_wall in ia.K_WALLS:
        w = ia.wall_run(CASE["SP"], "ideal", k_wall, K_D)
        assert not w.stopped and not w.bouncing and w.steady == pytest.approx(w.expected, rel=1e-3)


def test_mpc_fast_bounces_on_a_stiff_wall_and_rests_on_a_soft_one() -> None:
    """The README's finding: at Table I's gains (K_q = 360 N·m/rad) MPC-fast, as printed and
    with the observer, comes to rest against the 1e3 N·m/rad wall and keeps bouncing against
    the 1e4 one (a limit cycle, not a slow decay); asked for K_d = 150 it rests on both, and
    SP rests on both at its Table I gains."""
    for label in ("MPC-fast, (14) as printed", "MPC-fast, τ_ext observer"):
        soft, stiff = (ia.wall_run(CASE[label], "ideal", k, None) for k in ia.K_WALLS)
        assert not soft.bouncing and stiff.bouncing and not stiff.stopped
        assert not ia.wall_run(CASE[label], "ideal", ia.K_WALLS[-1], K_D).bouncing
    assert not ia.wall_run(CASE["SP"], "ideal", ia.K_WALLS[-1], None).bouncing


def test_a_scenario_carries_a_wall_and_a_push() -> None:
    for settings in (
        {"disturbance": "wall", "q_wall": -0.1, "k_wall": 5e3, "d_wall": 2.0},
        {"disturbance": "push", "tau_push": -4.0, "t_push": 1.0, "t_release": 2.0},
    ):
        sc = Scenario.from_settings({"controller": "sp", **settings})
        assert Scenario.from_settings(sc.settings()) == sc
        assert {k: sc.settings()[k] for k in settings} == settings


@pytest.mark.parametrize(
    ("settings", "name"),
    [
        ({"disturbance": "wall", "q_wall": 0.0}, "q_wall"),
        ({"disturbance": "wall", "k_wall": -1.0}, "k_wall"),
        ({"disturbance": "push", "t_push": 2.0, "t_release": 1.0}, "t_release"),
        ({"K_O": -1.0}, "K_O"),
    ],
)
def test_bad_interaction_settings_are_refused_in_one_line(settings: dict, name: str) -> None:
    with pytest.raises(ParameterError) as e:
        Scenario.from_settings({"controller": "mpc-fast", **settings})
    assert e.value.name == name and "\n" not in str(e.value)


def test_a_sticking_gear_against_a_wall_is_refused() -> None:
    real = Realism(coulomb=2.0, stiction=True)
    with pytest.raises(ParameterError, match="plant.stiction"):
        simulate("sp", "septic", duration=0.1, disturbance=Wall(), realism=real)


def test_reproduce_interaction_writes_its_files(tmp_path) -> None:  # noqa: ANN001
    """``fjmpc-lab reproduce interaction``: the tables, the CSV and the figure (slow: ~60 runs)."""
    from fjmpc_lab.cli import main

    assert main(["reproduce", "interaction", "--out", str(tmp_path), "--quiet"]) == 0
    md = (tmp_path / "interaction.md").read_text(encoding="utf-8")
    assert "MPC-fast, τ_ext observer" in md and "K_d = 150" in md
    assert (tmp_path / "interaction.png").stat().st_size > 10_000
    with (tmp_path / "interaction.csv").open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    walls = (4 * 2 + 2) * len(ia.K_WALLS)  # K_d and Table I for the four with a K_d, Table I for two
    assert len(rows) == 2 * (4 * len(ia.K_DS) + 2 + walls)
    assert not any(math.isnan(float(r["K_perceived"])) for r in rows if r["experiment"] == "push")
