"""The summary figure of a sweep: the first metric over the grid, and its distribution over the samples.

* a 2-D grid: one heat map per controller over the two axes (the mean over the samples at
  each point; runs stopped or failed count as missing, NaN, and show white);
* a 1-D grid: the metric against the axis, one line per controller;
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


def _values(table: Any, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_pylist(), dtype=object)


def summary_figure(spec: Spec, table: Any, path: Path) -> Path:
    """Draw the summary of ``table`` (the results) for ``spec`` into ``path`` (PNG)."""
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
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        if panel.startswith("heat:"):
            c = panel[5:]
            a, b = grid
            va, vb = spec.grid[a], spec.grid[b]
            xa, xb = _values(table, a), _values(table, b)
            Z = np.full((len(va), len(vb)), math.nan)
            for i, u in enumerate(va):
                for j, v in enumerate(vb):
                    sel = (ctrl == c) & (xa == u) & (xb == v)
                    vals = y_ok[sel]
                    Z[i, j] = np.nanmean(vals) if np.any(np.isfinite(vals)) else math.nan
            im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(vb)), [f"{v:g}" if isinstance(v, float) else str(v) for v in vb], fontsize=7)
            ax.set_yticks(range(len(va)), [f"{v:g}" if isinstance(v, float) else str(v) for v in va], fontsize=7)
            ax.set_xlabel(b)
            ax.set_ylabel(a)
            ax.set_title(f"{label[c]}: {metric}", fontsize=9)
            fig.colorbar(im, ax=ax, shrink=0.85)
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
            ax.set_xticks(range(len(va)), [f"{v:g}" if isinstance(v, float) else str(v) for v in va], fontsize=7)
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
    fig.suptitle(f"{spec.reference}, {len(table)} runs", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["summary_figure"]
