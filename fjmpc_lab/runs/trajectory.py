"""A finished run: its arrays, its metrics and its CSV."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload

import numpy as np

from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.safety import SafetyStop
from fjmpc_lab.engine.schema import CSV, CSV_COLUMNS, LOG_COLUMNS, Block, csv_columns
from fjmpc_lab.runs.csvio import write_csv
from fjmpc_lab.runs.metrics import METRICS, Metrics, qp_figures

if TYPE_CHECKING:
    from fjmpc_lab.engine.controllers import Controller
    from fjmpc_lab.engine.references import Reference

__all__ = ["CSV_COLUMNS", "LOG_COLUMNS", "Trajectory", "compute_metrics"]


class _Column:
    """A column of ``Trajectory.columns`` read as an attribute (``tr.q``), typed np.ndarray."""

    def __init__(self, doc: str) -> None:
        self.__doc__ = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, owner: type) -> _Column: ...
    @overload
    def __get__(self, obj: Trajectory, owner: type) -> np.ndarray: ...
    def __get__(self, obj: Trajectory | None, owner: type) -> np.ndarray | _Column:
        return self if obj is None else obj.columns[self.name]


_DOC = {c.name: f"{c.description} [{c.unit}], one entry per step" if c.unit else c.description for c in CSV}


@dataclass
class Trajectory:
    """Arrays of one run, one entry per control step: ``columns`` by name (``CSV_COLUMNS``),
    each also an attribute (``tr.q``, ``tr.tau_m_cmd``; units in ``fjmpc_lab.engine.schema``).

    ``joint`` is the model the controller was built on, ``plant`` the true plant (the same
    unless ``realism`` sets ``plant.*``); the state columns and every metric are the truth,
    the ``*_meas`` columns what the controller measured."""

    columns: dict[str, np.ndarray]
    controller: str
    reference: str
    joint: JointParams
    gains: Gains
    final: float | None = None  # final value of a step-like reference [rad]
    stop: SafetyStop | None = None
    has_qp: bool = False  # the controller solves a QP every step (``Controller.has_qp``)
    plant: JointParams | None = None  # the true plant (None: the model ``joint``)
    realism: Realism = field(default_factory=Realism)
    _metrics: dict[str, float] | None = field(default=None, repr=False)

    t = _Column(_DOC["t"])
    q_d = _Column(_DOC["q_d"])
    dq_d = _Column(_DOC["dq_d"])
    q = _Column(_DOC["q"])
    dq = _Column(_DOC["dq"])
    theta = _Column(_DOC["theta"])
    dtheta = _Column(_DOC["dtheta"])
    tau = _Column(_DOC["tau"])
    tau_m_cmd = _Column(_DOC["tau_m_cmd"])
    tau_m = _Column(_DOC["tau_m"])
    tau_m_slow = _Column(_DOC["tau_m_slow"])
    tau_m_fast = _Column(_DOC["tau_m_fast"])
    qp_solve_s = _Column(_DOC["qp_solve_s"])
    qp_status = _Column(_DOC["qp_status"])
    tau_ext = _Column(_DOC["tau_ext"])
    q_meas = _Column(_DOC["q_meas"])
    dq_meas = _Column(_DOC["dq_meas"])
    theta_meas = _Column(_DOC["theta_meas"])
    dtheta_meas = _Column(_DOC["dtheta_meas"])
    tau_meas = _Column(_DOC["tau_meas"])
    dtau_meas = _Column(_DOC["dtau_meas"])

    @classmethod
    def from_block(
        cls,
        block: Block,
        controller: Controller,
        reference: Reference,
        *,
        plant: JointParams | None = None,
        realism: Realism | None = None,
    ) -> Trajectory:
        """The trajectory of a finished run's ``block`` (τ = K(θ − q) with the true plant's K).

        Args:
            plant: the true plant's parameters (the controller's joint if None).
            realism: what the run's plant and sensors were (the ideal twin if None).
        """
        true = plant or controller.joint
        cols = csv_columns(block, true.K)
        name = type(reference).__name__.lower()
        return cls(
            cols,
            controller.name,
            name,
            controller.joint,
            controller.gains,
            reference.final,
            block.stop,
            type(controller).has_qp,
            true,
            realism or Realism(),
        )

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def metrics(self) -> dict[str, float]:
        """Tracking and effort figures of the run (NaN where one does not apply)."""
        if self._metrics is None:
            self._metrics = compute_metrics(self)
        return self._metrics

    def to_csv(self, path: str | Path) -> Path:
        """Write the columns of ``CSV_COLUMNS`` with a header line, "%.10g" values; returns the path."""
        return write_csv(path, CSV_COLUMNS, np.column_stack([self.columns[c] for c in CSV_COLUMNS]))


def compute_metrics(tr: Trajectory) -> dict[str, Any]:
    """RMSEs, torque effort and saturation, overshoot and settling, QP timing, stop (``Metrics``)."""
    c = tr.columns
    n = len(c["t"])
    acc = Metrics((1,), tr.final or 0.0, tr.joint.Ts)
    col = {name: c[name][:, None] for name in ("q", "dq", "q_d", "dq_d", "tau_m_cmd", "tau_m", "qp_status")}
    acc.add_block(
        col["q"], col["dq"], col["q_d"], col["dq_d"], col["tau_m_cmd"], col["tau_m"], tr.joint.tau_max, col["qp_status"]
    )
    m: dict[str, Any] = {name: v.item() for name, v in acc.figures(c["t"]).items()}
    solve = c["qp_solve_s"]
    qp = qp_figures(solve[:, None], np.array([n]), tr.joint.Ts)
    has_qp = tr.has_qp and n > 0
    m["qp_solve_median_s"] = qp["qp_solve_median_s"].item() if has_qp else math.nan
    m["qp_solve_p99_s"] = qp["qp_solve_p99_s"].item() if has_qp else math.nan
    m["qp_deadline_misses"] = int(qp["qp_deadline_misses"].item())
    m["safety_stop_t"] = tr.stop.t if tr.stop else math.nan
    return {name: m[name] for name in METRICS}
