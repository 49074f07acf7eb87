"""Every registered controller on one reference, beside the paper's hardware figures (Table II).

The paper's figures (hardware, chirp 0 → ~4 Hz, 20 s: position RMSE [rad], velocity RMSE
[rad/s], remark) are each controller's ``paper_table2`` and ``paper_note``.
"""

from __future__ import annotations

import math
from typing import Any

from fjmpc_lab.engine.controllers import CONTROLLERS
from fjmpc_lab.engine.controllers.registry import paper_table2
from fjmpc_lab.runs.simulate import simulate
from fjmpc_lab.runs.trajectory import Trajectory


def run_comparison(reference: str = "chirp", **kwargs: Any) -> dict[str, Trajectory]:
    """``simulate`` every controller with its preset on ``reference``; kwargs go to simulate."""
    return {name: simulate(name, reference, **kwargs) for name in CONTROLLERS}


def table_rows(runs: dict[str, Trajectory]) -> list[dict[str, Any]]:
    """One row per controller: our metrics beside the paper's Table II figures."""
    rows = []
    for name, tr in runs.items():
        m = tr.metrics
        paper = paper_table2(name)
        rows.append(
            {
                "controller": name,
                "pos_rmse": m["pos_rmse"],
                "vel_rmse": m["vel_rmse"],
                "max_abs_tau_m_cmd": m["max_abs_tau_m_cmd"],
                "saturated_fraction": m["saturated_fraction"],
                "stop": "-" if tr.stop is None else f"safety stop at {tr.stop.t:.2f} s",
                "paper_pos_rmse": paper[0],
                "paper_vel_rmse": paper[1],
                "paper_remark": paper[2],
            }
        )
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """Plain-text table like the paper's Table II, ours beside the hardware's."""
    head = (
        f"{'controller':<10} {'pos RMSE':>9} {'vel RMSE':>9} {'max|τ_m,cmd|':>13} {'saturated':>9}"
        f"  {'paper pos':>9} {'paper vel':>9}  remarks (ours | paper)"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        sat = r["saturated_fraction"]
        lines.append(
            f"{r['controller']:<10} {r['pos_rmse']:>9.4f} {r['vel_rmse']:>9.4f} {r['max_abs_tau_m_cmd']:>10.1f} N·m"
            f" {sat * 100 if not math.isnan(sat) else math.nan:>8.1f}%  {r['paper_pos_rmse']:>9.4f}"
            f" {r['paper_vel_rmse']:>9.4f}  {r['stop']} | {r['paper_remark']}"
        )
    return "\n".join(lines)
