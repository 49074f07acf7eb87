"""The true plant apart from the model, the measurement chain, the realism presets."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fjmpc_lab import JointParams, PendulumImpact, make_controller, make_reference, simulate
from fjmpc_lab.cli import main
from fjmpc_lab.engine.params import PRESETS
from fjmpc_lab.engine.plant import V_S, Plant
from fjmpc_lab.engine.realism import NAMES, REALISM, Realism, make_realism
from fjmpc_lab.engine.schema import CSV_COLUMNS, LOG_INDEX
from fjmpc_lab.engine.sensors import Sensors
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.simulate import Runner


def _table(tr) -> np.ndarray:  # noqa: ANN001
    """Every column of a run except the host's QP wall time."""
    return np.column_stack([tr.columns[c] for c in CSV_COLUMNS if c != "qp_solve_s"])


@pytest.mark.parametrize("name", ["motor-pd", "sp", "mpc-slow", "mpc-fast", "mpc-full"])
def test_the_ideal_realism_is_the_run_without_one_to_the_bit(name: str) -> None:
    """Realism() and a plant set equal to the model (plant.K = 362 …) give today's run exactly."""
    bare = simulate(name, "step", duration=1.0)
    assert np.array_equal(_table(bare), _table(simulate(name, "step", duration=1.0, realism=Realism())))
    equal = Realism(K=362.0, M=1.0, B=0.598, d_theta=0.0, d_q=0.0, mgl=0.0)
    assert np.array_equal(_table(bare), _table(simulate(name, "step", duration=1.0, realism=equal)))


@pytest.mark.parametrize("name", ["sp", "mpc-fast", "mpc-full"])
def test_the_measuring_loop_with_ideal_sensors_is_the_fast_loop(name: str) -> None:
    """The loop with the measurement chain, fed ideal sensors, steps exactly like the flat loop."""
    ctrl = make_controller(name, JointParams(), PRESETS[name])
    fast = Runner(ctrl, make_reference("septic")).advance(800)
    ctrl = make_controller(name, JointParams(), PRESETS[name])
    slow = Runner(ctrl, make_reference("septic"))._advance_measured(800)
    wall = LOG_INDEX["qp_solve_s"]  # the host's time, not the loop's arithmetic
    assert np.array_equal(np.delete(fast.log, wall, axis=1), np.delete(slow.log, wall, axis=1))
    tau = 362.0 * (slow.log[:, 2] - slow.log[:, 0])
    assert slow.meas is not None and np.array_equal(slow.meas[:, 4], tau)


def test_a_model_error_changes_the_run_not_the_controller() -> None:
    """plant.K = 290: another trajectory, the torque measured with the true K; the MPC's QP is the model's."""
    ctrl = make_controller("mpc-fast", JointParams(), PRESETS["mpc-fast"])
    H, Fz = ctrl.mpc.H.copy(), ctrl.mpc.Fz.copy()
    ideal = simulate("mpc-fast", "step", duration=1.0)
    tr = simulate(ctrl, "step", duration=1.0, realism=Realism(K=290.0))
    assert np.max(np.abs(tr.q - ideal.q)) > 1e-3
    assert np.array_equal(ctrl.mpc.H, H) and np.array_equal(ctrl.mpc.Fz, Fz)
    assert ctrl.joint.K == 362.0 and tr.joint.K == 362.0 and tr.plant is not None and tr.plant.K == 290.0
    assert np.allclose(tr.tau, 290.0 * (tr.theta - tr.q), rtol=0, atol=1e-12)
    assert np.array_equal(tr.tau_meas, tr.tau)


def test_friction_takes_exactly_the_energy_it_dissipates() -> None:
    """Free joint, deflected: E(0) − E(T) = ∫ (d_q q̇² + d_θ θ̇² + τ_c θ̇ tanh(θ̇/v_s)) dt."""
    joint = JointParams(Ts=1e-4, d_q=0.05, d_theta=0.5)
    plant = Plant(joint, coulomb=2.0)
    x = (0.0, 0.0, 0.2, 3.0)
    xs = [x]
    for _ in range(20_000):  # 2 s: many reversals of θ̇ through the Coulomb kink
        x = plant.step(x, 0.0)
        xs.append(x)
    X = np.array(xs)
    E = plant.energy(X)
    p = plant.dissipation(X)
    work = float(np.sum(0.5 * (p[1:] + p[:-1])) * joint.Ts)
    assert E[0] - E[-1] == pytest.approx(work, rel=2e-5)
    assert E[-1] < 0.2 * E[0]  # friction has taken most of it: the check is not of a tiny loss


def test_the_friction_integrator_agrees_with_a_ten_times_finer_step() -> None:
    """RK4 at Ts/10 against Ts/100 on a torque sweep that reverses θ̇ again and again."""
    joint = JointParams(K=344.0, d_theta=0.5)
    coarse, fine = Plant(joint, coulomb=2.0), Plant(joint, substeps=100, coulomb=2.0)
    x = y = (0.0, 0.0, 0.0, 0.0)
    worst = 0.0
    for k in range(3000):
        t = k * joint.Ts
        u = 30.0 * math.sin(2.0 * math.pi * (0.5 + 1.5 * t) * t)
        x, y = coarse.step(x, u), fine.step(y, u)
        worst = max(worst, abs(x[0] - y[0]), abs(x[2] - y[2]))
    assert worst < 1e-5  # rad: below a 20-bit encoder's count (6e-6 rad) … twice over
    assert V_S == 0.01


def test_coulomb_friction_lets_the_motor_creep_below_tau_c_and_slide_above() -> None:
    """Motor alone (spring ≈ 0): below τ_c it settles at θ̇ = v_s·atanh(τ_m/τ_c), above it gains (τ_m − τ_c)/B."""
    plant = Plant(JointParams(K=1e-9), coulomb=2.0)
    x = (0.0, 0.0, 0.0, 0.0)
    for _ in range(500):
        x = plant.step(x, 1.0)
    assert x[3] == pytest.approx(V_S * math.atanh(1.0 / 2.0), rel=1e-6)
    x = (0.0, 0.0, 0.0, 0.0)
    for _ in range(100):
        x = plant.step(x, 4.0)
    v = x[3]
    for _ in range(100):
        x = plant.step(x, 4.0)
    assert (x[3] - v) / 0.1 == pytest.approx((4.0 - 2.0) / 0.598, rel=1e-6)


def _hw(**kw) -> Realism:  # noqa: ANN003
    return Realism(tau_noise=0.05, dtau="difference", **kw)


def test_the_same_seed_gives_the_same_csv_and_another_seed_another(tmp_path) -> None:  # noqa: ANN001
    """Noise is drawn from the seed: two runs with seed 3 write the same bytes, seed 4 others."""
    paths = []
    for i, seed in enumerate((3, 3, 4)):
        tr = simulate("sp", "step", duration=0.5, realism=_hw(seed=seed))
        paths.append(tr.to_csv(tmp_path / f"{i}.csv").read_bytes())
    assert paths[0] == paths[1] and paths[0] != paths[2]


def test_a_run_in_chunks_draws_the_same_noise_as_one_block() -> None:
    """The lab advances 50 steps at a time: the noise stream, filter and delay do not see the cut."""
    R = Realism(tau_noise=0.05, dtau="filtered", encoder_bits=16, delay=2, seed=7)
    one = Runner(make_controller("sp", JointParams(), PRESETS["sp"]), make_reference("step"), realism=R).advance(600)
    runner = Runner(make_controller("sp", JointParams(), PRESETS["sp"]), make_reference("step"), realism=R)
    parts = [runner.advance(50) for _ in range(12)]
    assert np.array_equal(one.log, np.vstack([p.log for p in parts]))
    assert one.meas is not None and np.array_equal(one.meas, np.vstack([p.meas for p in parts]))


def test_encoders_count_and_velocities_are_differences_of_counts() -> None:
    tr = simulate("mpc-fast", "step", duration=0.5, realism=Realism(encoder_bits=12))
    res = 2.0 * math.pi / 2**12
    assert np.allclose(tr.q_meas / res, np.round(tr.q_meas / res), atol=1e-9)
    assert np.max(np.abs(tr.q_meas - tr.q)) <= 0.5 * res + 1e-12
    assert np.allclose(tr.dq_meas[1:], np.diff(tr.q_meas) / 1e-3, rtol=0, atol=1e-9)
    assert np.max(np.abs(tr.q_meas - tr.q)) > 0.1 * res  # it did quantise


def test_torque_sensor_noise_and_offset_have_their_statistics() -> None:
    """τ_meas − τ over a run: mean the offset, std the noise (a white Gaussian of 3000 draws)."""
    tr = simulate("mpc-fast", "step", duration=3.0, realism=Realism(tau_noise=0.2, tau_offset=0.5, seed=11))
    e = tr.tau_meas - tr.tau
    assert np.mean(e) == pytest.approx(0.5, abs=4 * 0.2 / math.sqrt(len(e)))
    assert np.std(e) == pytest.approx(0.2, rel=0.05)
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 0.06  # white


def test_the_filtered_rate_is_the_exact_first_order_response_to_a_ramp() -> None:
    """τ = c·t (noise off): the difference is c from the second sample, the filter gives c(1 − a^k)."""
    K, Ts, fc, c = 362.0, 1e-3, 20.0, 50.0  # c: torque slope [N·m/s]
    sensors = Sensors(Realism(dtau="filtered", dtau_cutoff=fc), K, Ts, (0.0, 0.0, 0.0, 0.0))
    a = math.exp(-2.0 * math.pi * fc * Ts)
    got = [sensors.measure((0.0, 0.0, c * k * Ts / K, 0.0), 0.0)[5] for k in range(200)]
    expect = [0.0] + [c * (1.0 - a**k) for k in range(1, 200)]
    assert np.allclose(got, expect, rtol=1e-9, atol=1e-9)


def test_a_computation_delay_applies_each_command_periods_later() -> None:
    tr = simulate("sp", "step", duration=0.5, realism=Realism(delay=3))
    clipped = np.clip(tr.tau_m_cmd, -100.0, 100.0)
    assert np.array_equal(tr.tau_m[3:], clipped[:-3]) and np.all(tr.tau_m[:3] == 0.0)


def test_a_differenced_noisy_torque_rate_raises_sps_peak_command_on_the_impact() -> None:
    """The paper's τ̇ "derived numerically, based on τ" with sensor noise: SP's command peaks higher."""
    ideal = simulate("sp", "hold", disturbance=PendulumImpact())
    noisy = simulate("sp", "hold", disturbance=PendulumImpact(), realism=_hw(seed=1))
    assert noisy.metrics["max_abs_tau_m_cmd"] > 1.5 * ideal.metrics["max_abs_tau_m_cmd"]


def test_set_realism_keeps_state_and_time_and_changes_the_plant() -> None:
    runner = Runner(make_controller("mpc-fast", JointParams(), PRESETS["mpc-fast"]), make_reference("step"))
    runner.advance(300)
    x, k = runner.x, runner.k
    runner.set_realism(make_realism("hardware"))
    assert runner.x == x and runner.k == k and runner.plant.params.K == 344.0 and runner.plant.coulomb == 2.0
    block = runner.advance(100)
    assert block.meas is not None and block.t[0] == pytest.approx(0.3)
    runner.set_realism(Realism())
    assert runner.plant.params == JointParams() and runner.advance(100).meas is None
    runner.set_controller(make_controller("sp", JointParams(K=500.0), PRESETS["sp"]))
    runner.set_realism(Realism(K=450.0))
    assert runner.plant.params.K == 450.0  # the true plant of the new controller's joint


def test_the_hardware_preset_is_registry_names_and_overrides_come_after_it() -> None:
    assert set(REALISM["hardware"]) <= set(NAMES) and REALISM["ideal"] == {}
    r = make_realism("hardware", {"plant.K": 300.0, "sensor.delay": 0})
    assert r.K == 300.0 and r.delay == 0 and r.coulomb == 2.0 and not r.ideal
    assert make_realism("ideal").ideal and Realism.from_settings(r.settings()) == r
    assert r.true_joint(JointParams()) == dataclasses.replace(JointParams(), K=300.0, d_theta=0.5)
    with pytest.raises(ParameterError, match="'realism'"):
        make_realism("lab")
    with pytest.raises(ParameterError, match="'sensor.bogus'"):
        Realism.from_settings({"sensor.bogus": 1})


@pytest.mark.parametrize(
    "item",
    [
        "plant.K=-1",
        "plant.M=0",
        "plant.B=nan",
        "plant.d_theta=-0.1",
        "plant.d_q=1e9",
        "plant.mgl=x",
        "plant.coulomb=-2",
        "sensor.encoder_bits=2.5",
        "sensor.encoder_bits=40",
        "sensor.tau_noise=-0.1",
        "sensor.tau_offset=1e6",
        "sensor.dtau=fancy",
        "sensor.dtau_cutoff=0",
        "sensor.delay=-1",
        "seed=-3",
        "impact=soft",
        "contact_stiffness=0",
    ],
)
def test_every_new_set_name_refuses_a_bad_value_in_one_line(item: str, capsys) -> None:  # noqa: ANN001
    assert main(["run", "--reference", "step", "--duration", "0.01", "--set", item]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"'{item.split('=')[0]}'" in err and "Traceback" not in err


def test_the_cli_refuses_an_unknown_realism(capsys) -> None:  # noqa: ANN001
    assert main(["compare", "--reference", "step", "--duration", "0.01", "--realism", "lab"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'realism'" in err and "ideal, hardware" in err


def test_run_with_a_model_error_prints_it_and_writes_the_measured_columns(tmp_path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "r.csv"
    args = [
        "run",
        "--controller",
        "sp",
        "--reference",
        "step",
        "--duration",
        "0.2",
        "--realism",
        "hardware",
        "--set",
        "plant.K=300",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert "plant.K=300" in capsys.readouterr().out
    head = out.read_text().splitlines()[0].split(",")
    assert head == list(CSV_COLUMNS) and head[-2:] == ["tau_meas", "dtau_meas"]


def test_the_closed_loop_on_the_true_plant_is_the_simulated_one() -> None:
    """``discrete_closed_loop(ctrl, plant)``: the matrix that steps the true plant under the model's controller."""
    from fjmpc_lab.analysis.eigen import discrete_closed_loop

    ctrl = make_controller("sp", JointParams(), PRESETS["sp"])
    true = Realism(K=290.0, d_theta=0.5).true_joint(ctrl.joint)
    A_cl = discrete_closed_loop(ctrl, true)
    assert not np.allclose(A_cl, discrete_closed_loop(ctrl))
    x0 = np.array([0.01, 0.0, 0.012, 0.0])
    tr = simulate(ctrl, "hold", duration=0.05, x0=x0, realism=Realism(K=290.0, d_theta=0.5))
    x = x0
    for k in range(1, 50):
        x = A_cl @ x
        assert np.allclose(x, [tr.q[k], tr.dq[k], tr.theta[k], tr.dtheta[k]], rtol=0, atol=1e-12)


def test_a_chain_switched_on_in_a_moving_joint_reads_its_rates() -> None:
    """Sensors started on a moving state: the first differences are the velocities, not a jump."""
    x0 = (0.1, 2.0, 0.12, 2.5)  # rad, rad/s
    y = Sensors(Realism(encoder_bits=20, dtau="filtered"), 362.0, 1e-3, x0).measure(x0, 0.0)
    assert y[1] == pytest.approx(2.0, abs=0.01) and y[3] == pytest.approx(2.5, abs=0.01)
    assert y[5] == pytest.approx(362.0 * 0.5, rel=1e-9)
