"""qpOASES (the paper's solver, through CasADi): DAQP's solutions, its iteration counts, its refusal."""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import sys

import numpy as np
import pytest

from fjmpc_lab.cli import main
from fjmpc_lab.engine.controllers import PRESETS, make_controller
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.solvers import available_solvers, check_solver, make_backend
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.simulate import simulate

if importlib.util.find_spec("casadi") is None:
    if os.environ.get("CI", "").lower() == "true":  # CI installs the test extra, which has it
        pytest.fail("casadi is missing under CI=true: pip install -e '.[test]'", pytrace=False)
    pytest.skip("qpoases needs casadi: pip install 'fjmpc-lab[qpoases]'", allow_module_level=True)

FAST = PRESETS["mpc-fast"]


def _fast_qps(N_C: int, n: int = 300, seed: int = 1) -> tuple[np.ndarray, list[tuple[np.ndarray, ...]]]:
    """H and n QPs of the MPC-fast preset at N_C: states z = [τ_fast, τ̇_fast] over the range a
    run reaches, and boxes as tight as the slow command leaves them (most with active bounds)."""
    mpc = make_controller("mpc-fast", JointParams(), dataclasses.replace(FAST, N_C=N_C)).mpc
    rng = np.random.default_rng(seed)
    qps = []
    for _ in range(n):
        z = rng.normal(size=2) * np.array([30.0, 3000.0])  # [N·m, N·m/s]
        slow = rng.uniform(-90.0, 90.0)  # τ_m,slow [N·m]: the box is ±τ_max − τ_m,slow
        qps.append((mpc.Fz @ z, np.full(N_C, -100.0 - slow), np.full(N_C, 100.0 - slow)))
    return mpc.H, qps


def _active(x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> int:
    return int(np.sum((x <= lb + 1e-9) | (x >= ub - 1e-9)))


@pytest.mark.parametrize("N_C", [1, 5, 20])
def test_qpoases_agrees_with_daqp_on_the_mpc_fast_qps(N_C: int) -> None:
    """Both are exact active-set methods: the same minimiser to 1e-6 N·m, bounds active or not."""
    H, qps = _fast_qps(N_C)
    daqp, qpoases = make_backend("daqp", H), make_backend("qpoases", H)
    active = 0
    for f, lb, ub in qps:
        x_ref, _ = daqp.solve(f, lb, ub)
        x, seconds = qpoases.solve(f, lb, ub)
        assert x is not None and seconds > 0.0
        np.testing.assert_allclose(x, x_ref, rtol=0.0, atol=1e-6)
        active += _active(x_ref, lb, ub) > 0
    assert 0.2 * len(qps) < active < len(qps)  # both kinds of QP were posed


def test_qpoases_in_the_loop_gives_daqps_run() -> None:
    """``solver=qpoases`` runs the 1 kHz loop; the chirp's commands are DAQP's to 1e-6 N·m."""
    ref = simulate("mpc-fast", "chirp", duration=3.0)
    tr = simulate(
        make_controller("mpc-fast", JointParams(), dataclasses.replace(FAST, solver="qpoases")), "chirp", duration=3.0
    )
    np.testing.assert_allclose(tr.tau_m, ref.tau_m, rtol=0.0, atol=1e-6)
    assert np.all(tr.qp_solve_s > 0.0)


def test_iterations_count_the_active_bounds() -> None:
    """From the all-inactive start each working-set change adds or drops one bound: at least
    one per bound active at the solution, none for an unconstrained QP; the same QP, the same count."""
    H, qps = _fast_qps(5)
    backend = make_backend("qpoases", H)
    for f, lb, ub in qps:
        x, _ = backend.solve(f, lb, ub)
        it = backend.iterations()
        assert isinstance(it, int) and it >= _active(x, lb, ub)
        assert (it > 0) == (_active(x, lb, ub) > 0)
    f, lb, ub = qps[0]
    backend.solve(f, lb, ub)
    first = backend.iterations()
    backend.solve(*qps[1])
    backend.solve(f, lb, ub)
    assert backend.iterations() == first  # no warm start carried over from the QP before
    wide = np.full(5, 1e6)
    x, _ = backend.solve(f, -wide, wide)
    assert backend.iterations() == 0
    np.testing.assert_allclose(x, -np.linalg.solve(H, f), rtol=1e-9)


def test_iterations_grow_with_the_active_bounds_and_with_N_C() -> None:
    """One vibrating state, a box that tightens: more bounds active, more iterations; and the
    saturating transient takes more iterations the more inputs N_C it has to place."""
    z = np.array([40.0, 6000.0])
    counts = []
    for N_C in (1, 2, 5, 10, 20):
        mpc = make_controller("mpc-fast", JointParams(), dataclasses.replace(FAST, N_C=N_C)).mpc
        backend = make_backend("qpoases", mpc.H)
        f = mpc.Fz @ z
        by_box = []
        for limit in (200.0, 50.0, 20.0, 5.0):
            x, _ = backend.solve(f, np.full(N_C, -limit), np.full(N_C, limit))
            by_box.append((_active(x, np.full(N_C, -limit), np.full(N_C, limit)), backend.iterations()))
        assert by_box == sorted(by_box)  # active bounds and iterations rise together
        counts.append(by_box[-1][1])
    assert counts == sorted(counts) and counts[-1] > counts[0] > 0


def test_feasibility_map_reports_qpoases_iterations() -> None:
    """The Fig. 4 map gives qpOASES's iterations beside its times, and NaN for DAQP (no count)."""
    from fjmpc_lab.analysis.feasibility import feasibility_map

    fm = feasibility_map(("mpc-fast", "mpc-full"), (20,), (1, 5), ("daqp", "qpoases"), record_steps=40, budget_s=0.002)
    assert fm.iterations_median is not None and fm.iterations_max is not None
    assert np.all(np.isnan(fm.iterations_max[:, 0]))
    its = fm.iterations_max[:, 1]
    assert np.all(its[..., 1] >= 1) and np.all(its[..., 1] >= its[..., 0])  # the step saturates N_C = 5
    rows = [r for r in fm.rows() if r["solver"] == "qpoases"]
    assert len(rows) == 4 and all(float(r["iterations_max"]).is_integer() for r in rows)


def test_qpoases_is_refused_in_one_line_without_casadi(monkeypatch, capsys) -> None:  # noqa: ANN001
    """Without CasADi the name is refused where the QP is built, naming ``solver`` and the install."""
    assert "qpoases" in available_solvers()
    monkeypatch.setitem(sys.modules, "casadi", None)  # as if it were not installed
    assert "qpoases" not in available_solvers()
    with pytest.raises(ParameterError, match=r"'solver'.*pip install"):
        check_solver("qpoases")
    with pytest.raises(SystemExit) as e:
        sys.exit(main(["run", "--set", "solver=qpoases", "--duration", "0.1"]))
    assert e.value.code == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1 and "'solver'" in lines[0] and "casadi" in lines[0].lower()


def test_the_fig4_map_counts_qpoases_iterations_and_draws_them() -> None:
    """The map reads qpOASES's iterations per cell (DAQP's stay NaN: it does not count them), and
    the figure adds a row of panels for them. More inputs N_C never need fewer, and at N_C = 5
    the four-state MPC-full needs more than MPC-fast (its Hessian is worse conditioned: it adds
    bounds it later drops), the model-size effect that host times on a shared machine hide."""
    from fjmpc_lab.analysis import feasibility, figures

    fm = feasibility.feasibility_map(("mpc-fast", "mpc-full"), (20,), (1, 5), ("daqp", "qpoases"), record_steps=40)
    assert fm.iterations_max is not None
    d, q = fm.solvers.index("daqp"), fm.solvers.index("qpoases")
    assert np.all(np.isnan(fm.iterations_max[:, d]))
    its = fm.iterations_max[:, q, 0]
    assert np.all(its >= 0) and np.all(its == np.round(its))
    assert np.all(its[:, 1] >= its[:, 0])
    assert its[1, 1] > its[0, 1] > 0  # mpc-full, mpc-fast at N_C = 5
    fig = figures.plot_fig4(fm)
    titles = [ax.get_title() for ax in fig.axes]
    assert sum("iterations" in t for t in titles) == 2
