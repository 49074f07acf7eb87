"""The metrics accumulator: steps or blocks, one run or many, a joint or several, the same figures."""

from __future__ import annotations

import math

import numpy as np

from fjmpc_lab.runs.metrics import CLIP, SAT, Metrics


def _data(steps: int, shape: tuple[int, ...], seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    rise = 0.3 * (1 - np.exp(-np.arange(steps) / 50.0))
    q = rise[(slice(None),) + (None,) * len(shape)] + 0.001 * rng.standard_normal((steps, *shape))
    cmd = 150.0 * rng.standard_normal((steps, *shape))
    return {
        "q": q,
        "dq": rng.standard_normal((steps, *shape)),
        "q_d": np.full((steps, *shape), 0.3),
        "dq_d": np.zeros((steps, *shape)),
        "cmd": cmd,
        "tau_m": np.clip(cmd, -100.0, 100.0),
    }


def test_steps_and_blocks_of_runs_and_joints_give_the_numpy_figures() -> None:
    steps, shape, Ts = 400, (3, 2), 1e-3  # 3 runs of a 2-joint arm
    d = _data(steps, shape)
    final = np.array([[0.3, 0.3], [0.3, 0.0], [-0.3, 0.3]])
    d["q"][:, 2, 0] *= -1.0  # the run with a negative final value moves down
    by_step, by_block = Metrics(shape, final, Ts), Metrics(shape, final, Ts)
    tau_max = np.full(shape, 100.0)
    for k in range(steps):
        by_step.add_step(
            d["q"][k],
            d["dq"][k],
            d["q_d"][k] * np.sign(final + 0.0),
            d["dq_d"][k],
            d["cmd"][k],
            d["tau_m"][k],
            tau_max * SAT,
            tau_max * CLIP,
        )
    q_d = d["q_d"] * np.sign(final + 0.0)
    for part in (slice(0, 150), slice(150, steps)):
        by_block.add_block(
            d["q"][part], d["dq"][part], q_d[part], d["dq_d"][part], d["cmd"][part], d["tau_m"][part], 100.0
        )
    a, b = by_step.figures(), by_block.figures()
    want_rmse = np.sqrt(np.mean((d["q"] - q_d) ** 2, axis=0))
    for m in (a, b):
        assert m["pos_rmse"].shape == shape
        assert np.allclose(m["pos_rmse"], want_rmse, rtol=1e-12)
        assert np.array_equal(m["max_abs_tau_m_cmd"], np.max(np.abs(d["cmd"]), axis=0))
        assert np.array_equal(m["saturated_fraction"], np.mean(np.abs(d["tau_m"]) >= 100.0 * SAT, axis=0))
        assert np.array_equal(m["clipped_fraction"], np.mean(np.abs(d["cmd"]) > 100.0 * CLIP, axis=0))
        assert math.isnan(m["settling_time_s"][1, 1]) and math.isnan(m["overshoot_pct"][1, 1])  # no final value
    for name in ("steps", "max_abs_tau_m_cmd", "saturated_fraction", "clipped_fraction", "settling_time_s"):
        assert np.array_equal(a[name], b[name], equal_nan=True), name
    # settling: the step after the last one outside the 2 % band
    out = np.abs(d["q"][:, 0, 0] - 0.3) > 0.02 * 0.3
    assert a["settling_time_s"][0, 0] == (np.flatnonzero(out)[-1] + 1) * Ts


def test_one_block_of_a_run_is_numpys_mean_exactly() -> None:
    d = _data(5000, (1,), seed=3)
    m = Metrics((1,), 0.3)
    m.add_block(d["q"], d["dq"], d["q_d"], d["dq_d"], d["cmd"], d["tau_m"], 100.0)
    f = m.figures()
    assert f["pos_rmse"][0] == float(np.sqrt(np.mean((d["q"][:, 0] - 0.3) ** 2)))
    assert f["vel_rmse"][0] == float(np.sqrt(np.mean(d["dq"][:, 0] ** 2)))


def test_no_steps_give_nan_figures() -> None:
    f = Metrics((2,), 0.3).figures()
    assert np.array_equal(f["steps"], [0, 0])
    assert np.all(np.isnan(f["pos_rmse"])) and np.all(np.isnan(f["max_abs_tau_m_cmd"]))
    assert np.all(np.isnan(f["overshoot_pct"])) and np.all(np.isnan(f["settling_time_s"]))
