"""A finished run: its arrays, its metrics and its CSV."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fjmpc_lab.controllers.base import STATUS_FALLBACK
from fjmpc_lab.params import Gains, JointParams
from fjmpc_lab.safety import SafetyStop

if TYPE_CHECKING:
    from fjmpc_lab.controllers import Controller
    from fjmpc_lab.references import Reference
    from fjmpc_lab.simulate import Block

#: columns of ``Block.log``: state, controller output, applied torque
LOG_COLUMNS = (
    "q",
    "dq",
    "theta",
    "dtheta",
    "tau_m_cmd",
    "tau_m_slow",
    "tau_m_fast",
    "qp_solve_s",
    "qp_status",
    "tau_m",
)

#: columns of the CSV export, in order (SI units)
CSV_COLUMNS = (
    "t", "q_d", "dq_d", "q", "dq", "theta", "dtheta", "tau", "tau_m_cmd", "tau_m",
    "tau_m_slow", "tau_m_fast", "qp_solve_s", "qp_status", "tau_ext",
)  # fmt: skip


@dataclass
class Trajectory:
    """Arrays of one run, one entry per control step (see ``CSV_COLUMNS`` for their names)."""

    columns: dict[str, np.ndarray]
    controller: str
    reference: str
    joint: JointParams
    gains: Gains
    final: float | None = None  # final value of a step-like reference [rad]
    stop: SafetyStop | None = None
    _metrics: dict[str, float] | None = field(default=None, repr=False)

    @classmethod
    def from_block(cls, block: Block, controller: Controller, reference: Reference) -> Trajectory:
        log = {name: block.log[:, i] for i, name in enumerate(LOG_COLUMNS)}
        K = controller.joint.K
        cols = {
            "t": block.t,
            "q_d": block.r[:, 0],
            "dq_d": block.r[:, 1],
            **{k: log[k] for k in ("q", "dq", "theta", "dtheta")},
            "tau": K * (log["theta"] - log["q"]),
            **{k: log[k] for k in ("tau_m_cmd", "tau_m", "tau_m_slow", "tau_m_fast", "qp_solve_s", "qp_status")},
            "tau_ext": block.tau_ext,
        }
        name = type(reference).__name__.lower()
        return cls(cols, controller.name, name, controller.joint, controller.gains, reference.final, block.stop)

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("columns", {})
        if name in cols:
            return cols[name]
        raise AttributeError(name)

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def metrics(self) -> dict[str, float]:
        """Tracking and effort figures of the run (NaN where one does not apply)."""
        if self._metrics is None:
            self._metrics = compute_metrics(self)
        return self._metrics

    def to_csv(self, path: str | Path) -> Path:
        """Write the columns of ``CSV_COLUMNS`` with a header line; returns the path."""
        path = Path(path)
        data = np.column_stack([self.columns[c] for c in CSV_COLUMNS])
        np.savetxt(path, data, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")
        return path


def _settling_time(t: np.ndarray, q: np.ndarray, final: float, band: float = 0.02) -> float:
    outside = np.flatnonzero(np.abs(q - final) > band * abs(final))
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(q) - 1:
        return math.nan  # not settled by the end of the run
    return float(t[outside[-1] + 1])


def compute_metrics(tr: Trajectory) -> dict[str, Any]:
    """RMSEs, torque effort and saturation, overshoot and settling, QP timing, stop."""
    c = tr.columns
    n = len(c["t"])
    nan = math.nan
    tau_max, Ts = tr.joint.tau_max, tr.joint.Ts
    solve = c["qp_solve_s"]
    has_qp = tr.controller.startswith("mpc") and n > 0
    m: dict[str, Any] = {
        "steps": n,
        "pos_rmse": float(np.sqrt(np.mean((c["q"] - c["q_d"]) ** 2))) if n else nan,
        "vel_rmse": float(np.sqrt(np.mean((c["dq"] - c["dq_d"]) ** 2))) if n else nan,
        "max_abs_tau_m_cmd": float(np.max(np.abs(c["tau_m_cmd"]))) if n else nan,
        "saturated_fraction": float(np.mean(np.abs(c["tau_m"]) >= tau_max * (1 - 1e-9))) if n else nan,
        "clipped_fraction": float(np.mean(np.abs(c["tau_m_cmd"]) > tau_max * (1 + 1e-9))) if n else nan,
        "overshoot_pct": nan,
        "settling_time_s": nan,
        "qp_solve_median_s": float(np.median(solve)) if has_qp else nan,
        "qp_solve_p99_s": float(np.percentile(solve, 99)) if has_qp else nan,
        "qp_deadline_misses": int(np.sum(solve > Ts)),
        "qp_failures": int(np.sum(c["qp_status"] == STATUS_FALLBACK)),
        "safety_stop_t": tr.stop.t if tr.stop else nan,
    }
    if tr.final and n:
        s = math.copysign(1.0, tr.final)
        m["overshoot_pct"] = max(0.0, (float(np.max(s * c["q"])) - abs(tr.final)) / abs(tr.final) * 100)
        m["settling_time_s"] = _settling_time(c["t"], c["q"], tr.final)
    return m
