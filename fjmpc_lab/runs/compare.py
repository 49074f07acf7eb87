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


#: the table's columns: header (its unit in brackets) and width
_COLUMNS = (
    ("controller", 10),
    ("pos RMSE [rad]", 14),
    ("vel RMSE [rad/s]", 16),
    ("max|τ_m,cmd| [N·m]", 18),
    ("saturated [%]", 13),
    ("paper pos [rad]", 15),
    ("paper vel [rad/s]", 17),
)


def format_table(rows: list[dict[str, Any]]) -> str:
    """Plain-text table like the paper's Table II, ours beside the hardware's; every header names its unit.

    The RMSEs are of the tracking error e = q_d − q and its rate ė = q̇_d − q̇ (the lab plots e in mrad).
    """
    (c, wc), *nums = _COLUMNS
    head = f"{c:<{wc}}" + "".join(f" {h:>{w}}" for h, w in nums[:4]) + " "
    head += "".join(f" {h:>{w}}" for h, w in nums[4:]) + "  remarks (ours | paper)"
    lines = [head, "-" * len(head)]
    w = [width for _, width in nums]
    for r in rows:
        sat = r["saturated_fraction"]
        lines.append(
            f"{r['controller']:<{wc}} {r['pos_rmse']:>{w[0]}.4f} {r['vel_rmse']:>{w[1]}.4f}"
            f" {r['max_abs_tau_m_cmd']:>{w[2]}.1f} {sat * 100 if not math.isnan(sat) else math.nan:>{w[3]}.1f}"
            f"  {r['paper_pos_rmse']:>{w[4]}.4f} {r['paper_vel_rmse']:>{w[5]}.4f}  {r['stop']} | {r['paper_remark']}"
        )
    return "\n".join(lines)
