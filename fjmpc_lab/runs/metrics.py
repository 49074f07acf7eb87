"""The run metrics, accumulated as the steps come: one accumulator for one run or many.

``Metrics`` keeps running sums, counts, peaks and the last step outside the settling band,
as arrays of a fixed ``shape``: ``(runs,)`` for a batch, ``(1,)`` for one run (and, for an
n-joint arm, ``(runs, n)``: every figure per joint, nothing to rewrite). Steps are added
one at a time (``add_step``, arrays of ``shape``: the batch's loop) or as blocks
(``add_block``, arrays of ``(steps, *shape)``: a finished trajectory, the lockstep's folds).
A block's sums are numpy's pairwise sums over its steps, added to the totals, so one block
of a whole run gives exactly ``np.mean`` of its columns. ``figures`` returns the names of
``Trajectory.metrics``:

* ``steps``; ``pos_rmse`` [rad], ``vel_rmse`` [rad/s]: RMS of q − q_d, q̇ − q̇_d;
* ``max_abs_tau_m_cmd`` [N·m] (NaN once a command was NaN);
* ``saturated_fraction``: steps with |τ_m| at τ_max (within 1e-9 relative);
  ``clipped_fraction``: steps whose |τ_m,cmd| exceeds τ_max (by 1e-9 relative);
* ``overshoot_pct``, ``settling_time_s`` [s] (2 % band about the final value; NaN if the
  run ends outside it), for a step-like reference (``final`` ≠ 0);
* ``qp_failures``: steps whose QP fell back (``STATUS_FALLBACK``).

The QP wall times are kept whole by their users (their median needs every value): their
figures come from ``qp_figures`` over the stored times, or, live, from ``RunningMedian``.
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np

from fjmpc_lab.engine.controllers.base import STATUS_FALLBACK

#: the figures of ``Trajectory.metrics``, in its order
METRICS = (
    "steps",
    "pos_rmse",
    "vel_rmse",
    "max_abs_tau_m_cmd",
    "saturated_fraction",
    "clipped_fraction",
    "overshoot_pct",
    "settling_time_s",
    "qp_solve_median_s",
    "qp_solve_p99_s",
    "qp_deadline_misses",
    "qp_failures",
    "safety_stop_t",
)

#: |τ_m| at or above τ_max·SAT is saturated; |τ_m,cmd| above τ_max·CLIP was clipped
SAT, CLIP = 1 - 1e-9, 1 + 1e-9
BAND = 0.02  #: the settling band, relative to the final value


class Metrics:
    """Running figures of runs stepped together; see the module doc.

    Args:
        shape: the shape of one step's values, ``(runs,)`` (or ``(runs, joints)``).
        final: each run's final reference value [rad] (0 or NaN: no step-like reference).
        Ts: the period [s] (settling time = steps · Ts).
    """

    def __init__(self, shape: tuple[int, ...], final: np.ndarray | float = 0.0, Ts: float = 1e-3) -> None:
        self.shape, self.Ts = shape, Ts
        self.k = 0  # steps added (to every run: a stopped run's row is replaced by its snapshot, ``take``)
        self.steps = np.zeros(shape, np.int64)
        self.se_q = np.zeros(shape)  # Σ (q − q_d)² [rad²]
        self.se_dq = np.zeros(shape)  # Σ (q̇ − q̇_d)² [rad²/s²]
        self.max_cmd = np.full(shape, -np.inf)  # max |τ_m,cmd| [N·m]
        self.saturated = np.zeros(shape)  # steps at the limit
        self.clipped = np.zeros(shape)  # steps clipped
        self.failures = np.zeros(shape)  # QP fallbacks
        f = np.broadcast_to(np.nan_to_num(np.asarray(final, float)), shape)
        self.final = f.copy()
        self.has_final = f != 0.0
        self.sign = np.where(f < 0, -1.0, 1.0)
        self.band = BAND * np.abs(f)
        self.peak = np.full(shape, -np.inf)  # max of sign(final)·q [rad]
        self.last_out = np.full(shape, -1.0)  # last step outside the band (−1: none)

    def add_step(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        q_d: Any,
        dq_d: Any,
        cmd: np.ndarray,
        tau_m: np.ndarray,
        sat_lim: np.ndarray,
        clip_lim: np.ndarray,
        status: np.ndarray | None = None,
    ) -> None:
        """One step of every run (arrays of ``shape``); ``sat_lim``, ``clip_lim`` = τ_max·SAT, τ_max·CLIP."""
        k = self.k
        self.k += 1
        self.steps += 1
        self.se_q += (q - q_d) ** 2
        self.se_dq += (dq - dq_d) ** 2
        np.maximum(self.max_cmd, np.abs(cmd), out=self.max_cmd)
        self.saturated += np.abs(tau_m) >= sat_lim
        self.clipped += np.abs(cmd) > clip_lim
        np.maximum(self.peak, self.sign * q, out=self.peak)
        self.last_out[np.abs(q - self.final) > self.band] = k
        if status is not None:
            self.failures += status == STATUS_FALLBACK

    def add_block(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        q_d: np.ndarray,
        dq_d: np.ndarray,
        cmd: np.ndarray,
        tau_m: np.ndarray,
        tau_max: np.ndarray | float,
        status: np.ndarray | None = None,
    ) -> None:
        """Steps of every run, arrays of ``(steps, *shape)``; ``tau_max`` [N·m] per step or one."""
        n = q.shape[0]
        if not n:
            return
        k0 = self.k
        self.k += n
        self.steps += n
        e = q - q_d
        self.se_q += np.sum(e * e, axis=0)
        e = dq - dq_d
        self.se_dq += np.sum(e * e, axis=0)
        self.max_cmd = np.maximum(self.max_cmd, np.max(np.abs(cmd), axis=0))
        self.saturated += np.count_nonzero(np.abs(tau_m) >= tau_max * SAT, axis=0)
        self.clipped += np.count_nonzero(np.abs(cmd) > tau_max * CLIP, axis=0)
        if self.has_final.any():
            self.peak = np.maximum(self.peak, np.max(self.sign * q, axis=0))
            out = np.abs(q - self.final) > self.band
            anywhere = out.any(axis=0)
            last = n - 1 - np.argmax(out[::-1], axis=0)
            self.last_out = np.where(anywhere, k0 + last, self.last_out)
        if status is not None:
            self.failures += np.count_nonzero(status == STATUS_FALLBACK, axis=0)

    def copy(self) -> Metrics:
        """A snapshot (e.g. of a run at its safety stop while its row steps on)."""
        m = Metrics.__new__(Metrics)
        m.__dict__ = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in self.__dict__.items()}
        return m

    def take(self, other: Metrics, where: np.ndarray) -> None:
        """Every figure of ``other`` where ``where`` (a mask of ``shape``) holds."""
        for name in ("steps", "se_q", "se_dq", "max_cmd", "saturated", "clipped", "failures", "peak", "last_out"):
            getattr(self, name)[where] = getattr(other, name)[where]

    def figures(self, t: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The figures so far, arrays of ``shape`` (NaN where none applies); the settling time
        is read off ``t`` [s], the steps' times, if given (one run), else (step + 1)·Ts."""
        n = self.steps.astype(float)
        none = n == 0
        with np.errstate(invalid="ignore", divide="ignore"):
            m = {
                "steps": self.steps.copy(),
                "pos_rmse": np.sqrt(self.se_q / n),
                "vel_rmse": np.sqrt(self.se_dq / n),
                "max_abs_tau_m_cmd": np.where(none, math.nan, self.max_cmd),
                "saturated_fraction": self.saturated / n,
                "clipped_fraction": self.clipped / n,
            }
            has = self.has_final & ~none
            absf = np.where(has, np.abs(self.final), 1.0)
            m["overshoot_pct"] = np.where(has, np.maximum(0.0, (self.peak - absf) / absf * 100), math.nan)
            last = self.last_out
            after = (
                (last + 1) * self.Ts
                if t is None or not len(t)
                else t[np.clip(last.astype(np.int64) + 1, 0, len(t) - 1)]
            )
            settle = np.where(last < 0, 0.0, np.where(last == self.steps - 1, math.nan, after))
            m["settling_time_s"] = np.where(has, settle, math.nan)
        m["qp_failures"] = self.failures.astype(np.int64)
        return m


def qp_figures(S: np.ndarray, steps: np.ndarray, Ts: float) -> dict[str, np.ndarray]:
    """Median, 99th percentile [s] and deadline misses (times above Ts [s]) of stored QP wall times.

    ``S`` is (steps, runs), run i's times ``S[:steps[i], i]``. Most runs of a batch hold the
    batch's shared time at every step: their figures come once, from one column.
    """
    n = S.shape[1]
    med, p99, miss = np.full(n, math.nan), np.full(n, math.nan), np.zeros(n)
    whole = steps == S.shape[0]  # the runs that ran to the end, at once
    W = S if whole.all() else S[:, whole]
    if W.shape[1] and W.shape[0]:
        same = np.all(W == W[:, :1], axis=0)
        cols = np.flatnonzero(whole)
        med[cols[same]], p99[cols[same]] = np.percentile(W[:, 0], [50, 99])
        miss[cols[same]] = np.sum(W[:, 0] > Ts)
        if not same.all():  # the others (their own backend at some step) one partition for all
            D = W[:, ~same]
            med[cols[~same]], p99[cols[~same]] = np.percentile(D, [50, 99], axis=0)
            miss[cols[~same]] = np.sum(D > Ts, axis=0)
    for i in np.flatnonzero(~whole & (steps > 0)):
        s = S[: steps[i], i].astype(float)
        med[i], p99[i], miss[i] = np.median(s), np.percentile(s, 99), np.sum(s > Ts)
    return {"qp_solve_median_s": med, "qp_solve_p99_s": p99, "qp_deadline_misses": miss}


class RunningMedian:
    """The median of a growing series in O(log n) per value (two heaps), and its maximum.

    For a live run whose figures are asked for every few steps: ``qp_figures`` would re-read
    every stored time on each ask.
    """

    def __init__(self) -> None:
        self._lo: list[float] = []  # the lower half, negated (a max-heap)
        self._hi: list[float] = []  # the upper half (a min-heap)
        self.max = -math.inf

    def extend(self, values: np.ndarray) -> None:
        if not len(values):
            return
        self.max = max(self.max, float(np.max(values)))
        lo, hi = self._lo, self._hi
        push, pop = heapq.heappush, heapq.heappop
        for s in values.tolist():
            if lo and s > -lo[0]:
                push(hi, s)
            else:
                push(lo, -s)
            if len(lo) > len(hi) + 1:
                push(hi, -pop(lo))
            elif len(hi) > len(lo):
                push(lo, -pop(hi))

    def median(self) -> float:
        if not self._lo:
            return math.nan
        if len(self._lo) > len(self._hi):
            return -self._lo[0]
        return (-self._lo[0] + self._hi[0]) / 2


__all__ = ["CLIP", "METRICS", "SAT", "Metrics", "RunningMedian", "qp_figures"]
