"""The summary figure of a sweep: the first metric over the grid, and its distribution over the samples.

* a 2-D grid: one heat map per controller over the two axes (the mean over the samples at
  each point, written in its cell; runs stopped or failed count as missing, NaN, and show
  white), all on one colour scale with one colour bar, so that a colour means one value in
  every panel (each panel's own scale drew 0.07 and 0.17 both yellow);
* a 1-D grid: the metric against the axis, one line per controller;
* grid values as tick labels with as few significant digits as keep them apart ("302", not
  "301.667");
* random axes: the metric's histogram per controller over every run, and the metric against
  the first random axis (a scatter), which is what a ±20 % model-error study asks about; the
  runs that stopped or failed are counted in the legend and ticked (x) on the scatter's axis.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fjmpc_lab.engine.controllers import CONTROLLERS

if TYPE_CHECKING:
    from fjmpc_lab.runs.sweep import Spec


def _color(name: str) -> str:
    cls = CONTROLLERS.get(name)
    return cls.color if cls is not None else "tab:gray"


def tick_labels(values: Any) -> list[str]:
    """Labels of the grid ``values``: numbers with the fewest significant digits (3 at least)
    that tell every value apart; other values as they are."""
    vals = list(values)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return [str(v) for v in vals]
    for digits in range(3, 16):
        labels = [f"{v:.{digits}g}" for v in vals]
        if len(set(labels)) == len(set(vals)):
            return labels
    return [repr(v) for v in vals]


def cell_text(v: float) -> str:
    """A heat-map cell's value, 3 significant digits."""
    return f"{v:.3g}" if math.isfinite(v) else ""


def _values(table: Any, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_pylist(), dtype=object)


def heat_grid(spec: Spec, table: Any, controller: str, y_ok: np.ndarray) -> np.ndarray:
    """The mean of ``y_ok`` (the metric, NaN where not ok) of ``controller`` at each point of
    the 2-D grid, shape (len(axis 1), len(axis 2)); NaN where no run was ok."""
    a, b = list(spec.grid)
    va, vb = spec.grid[a], spec.grid[b]
    ctrl, xa, xb = _values(table, "controller"), _values(table, a), _values(table, b)
    Z = np.full((len(va), len(vb)), math.nan)
    for i, u in enumerate(va):
        for j, v in enumerate(vb):
            vals = y_ok[(ctrl == controller) & (xa == u) & (xb == v)]
            Z[i, j] = np.nanmean(vals) if np.any(np.isfinite(vals)) else math.nan
    return Z


def shared_limits(grids: list[np.ndarray]) -> tuple[float, float]:
    """One colour range (lo, hi) over every heat map's finite values ((0, 1) if none)."""
    finite = np.concatenate([g[np.isfinite(g)] for g in grids]) if grids else np.array([])
    if not finite.size:
        return 0.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    return (lo, hi) if hi > lo else (lo - 0.5 * abs(lo or 1.0), hi + 0.5 * abs(hi or 1.0))


def summary_figure(spec: Spec, table: Any, path: Path) -> Path:
    """Draw the summary of ``table`` (the results) for ``spec`` into ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig = draw_summary(spec, table)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_summary(spec: Spec, table: Any) -> Any:
    """The summary figure of ``table`` for ``spec`` (a matplotlib Figure; close it after use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = spec.metrics[0]
    ctrl = _values(table, "controller")
    y = np.asarray(table.column(metric).to_numpy(zero_copy_only=False), dtype=float)
    ok = np.array([s == "ok" for s in table.column("status").to_pylist()])
    y_ok = np.where(ok, y, math.nan)
    grid = list(spec.grid)
    # each controller's label says how many of its runs stopped or failed (missing from the plots)
    label = {c: c + (f" ({n} not ok)" if (n := int(np.sum((ctrl == c) & ~ok))) else "") for c in spec.controllers}
    panels: list[str] = []
    if len(grid) == 2:
        panels += [f"heat:{c}" for c in spec.controllers]
    elif len(grid) == 1:
        panels.append("line")
    if spec.random:
        panels += ["hist", "scatter"]
    if not panels:
        panels.append("bar")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.9), squeeze=False, layout="constrained")
    heat = {p[5:]: heat_grid(spec, table, p[5:], y_ok) for p in panels if p.startswith("heat:")}
    lo, hi = shared_limits(list(heat.values()))
    heat_axes, im = [], None
    for ax, panel in zip(axes[0], panels, strict=True):
        if panel.startswith("heat:"):
            c = panel[5:]
            a, b = grid
            va, vb = spec.grid[a], spec.grid[b]
            Z = heat[c]
            im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis", vmin=lo, vmax=hi)
            for i in range(Z.shape[0]):
                for j in range(Z.shape[1]):
                    light = math.isfinite(Z[i, j]) and Z[i, j] > lo + 0.6 * (hi - lo)  # viridis' yellow end
                    ax.text(j, i, cell_text(Z[i, j]), ha="center", va="center", fontsize=8, color="k" if light else "w")
            ax.set_xticks(range(len(vb)), tick_labels(vb), fontsize=8)
            ax.set_yticks(range(len(va)), tick_labels(va), fontsize=8)
            ax.set_xlabel(b)
            ax.set_ylabel(a)
            ax.set_title(f"{label[c]}: {metric}", fontsize=9)
            heat_axes.append(ax)
        elif panel == "line":
            (a,) = grid
            va, xa = spec.grid[a], _values(table, a)
            for c in spec.controllers:
                means = [
                    np.nanmean(y_ok[(ctrl == c) & (xa == v)])
                    if np.any(np.isfinite(y_ok[(ctrl == c) & (xa == v)]))
                    else math.nan
                    for v in va
                ]
                ax.plot(range(len(va)), means, "o-", color=_color(c), label=label[c])
            ax.set_xticks(range(len(va)), tick_labels(va), fontsize=8)
            ax.set_xlabel(a)
            ax.set_ylabel(metric)
            ax.legend(fontsize=7)
        elif panel == "hist":
            finite = y_ok[np.isfinite(y_ok)]
            bins = np.linspace(finite.min(), finite.max(), 25) if finite.size and finite.min() < finite.max() else 10
            for c in spec.controllers:
                v = y_ok[(ctrl == c) & np.isfinite(y_ok)]
                if v.size:
                    ax.hist(v, bins=bins, alpha=0.6, color=_color(c), label=label[c])
            ax.set_xlabel(metric)
            ax.set_ylabel("runs")
            ax.legend(fontsize=7)
        elif panel == "scatter":
            r = next(iter(spec.random))
            xr = np.asarray(_values(table, r), dtype=float)
            for c in spec.controllers:
                sel = ctrl == c
                ax.plot(xr[sel], y_ok[sel], ".", color=_color(c), label=label[c], alpha=0.7)
                # the runs that stopped or failed, as ticks on the x axis at their value of the axis
                ax.plot(
                    xr[sel & ~ok],
                    np.full(int(np.sum(sel & ~ok)), 0.03),
                    "x",
                    color=_color(c),
                    alpha=0.7,
                    transform=ax.get_xaxis_transform(),
                )
            ax.set_xlabel(r)
            ax.set_ylabel(metric)
            ax.legend(fontsize=7)
        else:
            means = [np.nanmean(y_ok[ctrl == c]) for c in spec.controllers]
            ax.bar(range(len(means)), means, color=[_color(c) for c in spec.controllers])
            ax.set_xticks(range(len(means)), list(spec.controllers), fontsize=8)
            ax.set_ylabel(metric)
    if heat_axes and im is not None:  # one bar for every heat map: they share the scale
        fig.colorbar(im, ax=heat_axes, shrink=0.85, label=f"{metric} (one scale for every map)")
    fig.suptitle(f"{spec.reference}, {len(table)} runs", fontsize=10)
    return fig


__all__ = ["cell_text", "draw_summary", "heat_grid", "shared_limits", "summary_figure", "tick_labels"]
