"""The closed loop: stepping in blocks, live parameter changes, the safety stop, metrics, CSV."""

import dataclasses
import inspect

import numpy as np
import pytest

import fjmpc_lab
from fjmpc_lab import PRESETS, JointParams, PendulumImpact, Runner, SafetyEnvelope, make_controller, simulate
from fjmpc_lab.engine import schema
from fjmpc_lab.engine.controllers import Controller, ControlOutput
from fjmpc_lab.engine.references import Chirp, Septic, Step
from fjmpc_lab.runs.trajectory import CSV_COLUMNS, Trajectory


@pytest.mark.parametrize("name", ["sp", "mpc-fast", "mpc-full"])
def test_blocks_of_any_size_give_the_same_run(name):
    """Advancing in blocks of 1, 7 and 33 steps reproduces one whole run exactly."""
    whole = simulate(name, "septic", duration=0.6, disturbance=PendulumImpact(t_impact=0.2))
    for size in (1, 7, 33):
        runner = Runner(make_controller(name), Septic(), disturbance=PendulumImpact(t_impact=0.2))
        states = [runner.advance(size).x for _ in range(600 // size)]
        states.append(runner.advance(600 - size * (600 // size)).x)
        np.testing.assert_array_equal(
            np.vstack(states), np.column_stack([whole.q, whole.dq, whole.theta, whole.dtheta])
        )


def test_a_parameter_change_applies_at_the_next_step_and_keeps_the_state():
    """Swapping the controller (stiffer K) mid-run keeps time and state continuous."""
    runner = Runner(make_controller("mpc-fast"), Chirp())
    runner.advance(500)
    x_before, k_before = runner.x, runner.k
    joint = dataclasses.replace(JointParams(), K=800.0)
    runner.set_controller(make_controller("mpc-fast", joint, PRESETS["mpc-fast"]))
    block = runner.advance(10)
    assert block.x[0].tolist() == list(x_before)
    assert block.t[0] == pytest.approx(k_before * 1e-3)
    assert runner.plant.params.K == 800.0


def test_safety_stop_ends_the_run_and_keeps_its_data():
    """Leaving the envelope stops the run there, with its time and reason; the data so far stay."""
    tr = simulate("sp", "chirp", safety=SafetyEnvelope(dq_max=2.0))
    assert tr.stop is not None and "link speed" in tr.stop.reason
    assert len(tr) == round(tr.stop.t / 1e-3)
    assert np.max(np.abs(tr.dq)) <= 2.0  # the last logged state is inside the envelope
    assert tr.metrics["safety_stop_t"] == tr.stop.t


class _Pushing(Controller):
    """Positive feedback: pushes the link away from the reference."""

    name = "pushing"

    def compute(self, x, r):
        return ControlOutput(1e3 * x[0] + 1.0, 0.0, 0.0, 0.0, 0)


def test_divergence_stops_even_with_the_envelope_off():
    """A diverging loop is stopped once the state is absurd, not left to overflow."""
    ctrl = _Pushing(JointParams(tau_max=1e4), PRESETS["sp"])
    tr = simulate(ctrl, "hold", duration=120.0, safety=SafetyEnvelope(enabled=False))
    assert tr.stop is not None and "diverged" in tr.stop.reason
    assert np.all(np.isfinite(tr.q)) and len(tr) < 120_000


def test_metrics_of_a_step_response():
    """RMSE, overshoot and settling time are those of the logged arrays."""
    tr = simulate("motor-pd", Step(), duration=3.0)
    m = tr.metrics
    e = tr.q - tr.q_d
    assert m["pos_rmse"] == pytest.approx(np.sqrt(np.mean(e**2)))
    assert m["overshoot_pct"] == pytest.approx((tr.q.max() - 0.26) / 0.26 * 100)
    after = tr.t >= m["settling_time_s"]
    assert np.all(np.abs(tr.q[after] - 0.26) <= 0.02 * 0.26)
    assert np.abs(tr.q[~after][-1] - 0.26) > 0.02 * 0.26


def test_csv_is_the_text_savetxt_writes(tmp_path):
    """to_csv writes the bytes np.savetxt(fmt="%.10g") wrote, for a run and for awkward values."""
    import io

    from fjmpc_lab.runs.csvio import format_rows

    tr = simulate("mpc-fast", "chirp", duration=2.0)
    data = np.column_stack([tr.columns[c] for c in CSV_COLUMNS])
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")
    assert tr.to_csv(tmp_path / "r.csv").read_bytes() == buf.getvalue().encode()
    rng = np.random.default_rng(0)
    awkward = [
        0.0,
        -0.0,
        np.nan,
        np.inf,
        -np.inf,
        5e-324,
        1e-300,
        1e300,
        9999999999.5,
        0.5,
        2.5,
        12345678905.0,
        0.00099999999995,
        999.9999999999999,
        1e-5,
        1e16,
        1e23,
        0.1,
        1 / 3,
        2**53,
        -1e-4,
        1e10,
        99999.99999,
    ]
    values = np.concatenate(
        [
            rng.normal(size=30000) * 10.0 ** rng.integers(-30, 30, 30000),  # every exponent, fixed and e±XX
            np.round(rng.normal(size=3000), 3),  # trailing zeros
            (rng.integers(1, 10**10, 3000) + 0.5) * 10.0 ** rng.integers(-12, 3, 3000),  # halfway cases
            np.nextafter(10.0 ** rng.integers(-20, 20, 3000), np.inf),  # next to powers of ten
            np.array(awkward * 3),
        ]
    )
    table = values[: values.size // 3 * 3].reshape(-1, 3)
    expected = [",".join("%.10g" % v for v in row) for row in table]  # noqa: UP031 (what savetxt does)
    assert format_rows(table).decode().splitlines() == expected


def test_csv_round_trip(tmp_path):
    """The CSV holds every column at full precision."""
    tr = simulate("mpc-fast", "septic", duration=0.2)
    path = tr.to_csv(tmp_path / "r.csv")
    data = np.genfromtxt(path, delimiter=",", names=True)
    assert data.dtype.names == CSV_COLUMNS
    np.testing.assert_allclose(data["tau_m_fast"], tr.tau_m_fast, rtol=1e-9, atol=1e-12)


def test_the_log_is_the_state_the_controller_output_and_the_applied_torque():
    """Block.log's columns (schema.LOG) are laid out as Runner appends them: x, ControlOutput, τ_m."""
    assert schema.LOG_COLUMNS[:4] == ("q", "dq", "theta", "dtheta")
    assert len(schema.OUTPUT) == len(ControlOutput._fields) and schema.LOG_COLUMNS[-1] == "tau_m"
    block = Runner(make_controller("mpc-fast"), Step()).advance(300)
    tr = simulate("mpc-fast", Step(), duration=0.3)
    for name in set(schema.LOG_COLUMNS) - {"qp_solve_s"}:  # a wall time differs from run to run
        np.testing.assert_array_equal(block.column(name), getattr(tr, name))


def test_every_csv_column_is_a_typed_attribute():
    """Trajectory has one attribute per CSV column (no __getattr__), each the array of ``columns``."""
    tr = simulate("sp", "septic", duration=0.1)
    assert not hasattr(Trajectory, "__getattr__") and list(tr.columns) == list(CSV_COLUMNS)
    for name in CSV_COLUMNS:
        assert getattr(tr, name) is tr.columns[name] and inspect.getdoc(vars(Trajectory)[name])
    assert set(schema.UNITS) == set(CSV_COLUMNS) and schema.UNITS["tau"] == "N·m"


def test_public_functions_are_documented():
    """Every public class and function of the package's API has a docstring."""
    for name in fjmpc_lab.__all__:
        obj = getattr(fjmpc_lab, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), name


def test_no_garbage_collection_inside_the_steps() -> None:
    """The collector is off while steps run (its full passes stretched steps to 14-24 ms) and restored after."""
    import gc

    from fjmpc_lab.engine.references import make_reference

    seen = []
    ctrl = make_controller("sp")
    inner = ctrl.compute

    def compute(x, r):  # noqa: ANN001, ANN202
        seen.append(gc.isenabled())
        return inner(x, r)

    ctrl.compute = compute  # type: ignore[method-assign]
    runner = Runner(ctrl, make_reference("septic"))
    assert gc.isenabled()
    runner.advance(50)
    assert seen == [False] * 50 and gc.isenabled()
    gc.disable()
    try:
        runner.advance(5)
        assert not gc.isenabled()  # a caller's own setting is kept
    finally:
        gc.enable()


@pytest.mark.parametrize("measured", [False, True])
def test_csv_rows_hold_the_csv_columns_of_a_block(measured: bool) -> None:
    """The history's rows (``csv_rows``) and the CSV file's columns (``csv_columns``) hold each
    column as the schema defines it: the log's own, q_d and q̇_d from the reference, τ = K(θ − q),
    and the measurement as measured or, ideally, the state with τ and τ̇ = K(θ̇ − q̇)."""
    from fjmpc_lab.engine.schema import CSV_COLUMNS, LOG_COLUMNS, MEASURED, Block, csv_columns, csv_rows

    rng = np.random.default_rng(7)
    meas = rng.random((17, 6)) if measured else None
    block = Block(
        t=rng.random(17),
        r=rng.random((17, 2)),
        tau_ext=rng.random(17),
        log=rng.random((17, len(LOG_COLUMNS))),
        stop=None,
        meas=meas,
    )
    K = 362.0
    log = {name: block.log[:, i] for i, name in enumerate(LOG_COLUMNS)}
    tau = K * (log["theta"] - log["q"])
    want = {**log, "t": block.t, "q_d": block.r[:, 0], "dq_d": block.r[:, 1], "tau": tau, "tau_ext": block.tau_ext}
    if measured:
        want |= {c.name: block.meas[:, i] for i, c in enumerate(MEASURED)}
    else:
        want |= {
            "q_meas": log["q"],
            "dq_meas": log["dq"],
            "theta_meas": log["theta"],
            "dtheta_meas": log["dtheta"],
            "tau_meas": tau,
            "dtau_meas": K * (log["dtheta"] - log["dq"]),
        }
    rows, cols = csv_rows(block, K), csv_columns(block, K)
    assert list(cols) == list(CSV_COLUMNS)
    for i, name in enumerate(CSV_COLUMNS):
        assert np.array_equal(rows[:, i], want[name]) and np.array_equal(cols[name], want[name]), name
