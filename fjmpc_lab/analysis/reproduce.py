"""One-command reproduction of the paper's results as PNG + CSV files.

``reproduce("all", Path("out"))`` writes, for each of table2, fig4 … fig9, ``<name>.png``
and ``<name>.csv`` into ``out`` and returns the paths. The experiments:

* table2: all five controllers (Table I presets) on the chirp 0 → 4 Hz, 20 s; our RMSE
  beside the paper's hardware figures (``fjmpc_lab.runs.compare``).
* fig4: real-time feasibility over N_P × N_C per MPC structure and solver (``feasibility``).
* fig5: SP validity over K × γ_rf for ω_n ∈ {10, 15, 20} rad/s, 40 × 40 (``validity``).
* fig6: step 0 → 0.26 rad, 3 s; fig7: septic 0 → 0.26 rad (MPC-fast torque split);
  fig8: the chirp of table2 (velocities, torques); fig9: hold q_d = 0 with
  ``PendulumImpact()`` at 0.5 s.

Trajectory CSVs are long format (one ``controller`` column, then ``Trajectory``'s columns);
fig8's is decimated to every 5th step (200 Hz). A progress bar goes to stderr.

``realism="hardware"`` (a preset of ``fjmpc_lab.engine.realism.REALISM``) runs the experiments on
the hardware-like joint and writes into the subfolder ``out/hardware/``, so both sets sit
side by side under the same file names. fig4 (the QP's solve time over N_P × N_C) and fig5
(the SP validity map of the model) do not depend on the plant or the sensors and are written
only for the ideal twin; "all" with another realism writes table2, fig6 … fig9.
"""

from __future__ import annotations

import csv
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.trajectory import CSV_COLUMNS, Trajectory

WHICH = ("table2", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9")
#: not part of "all": the claims table of ``fjmpc_lab.analysis.claims`` (both realism presets at once)
CLAIMS = "claims"
MODEL_ONLY = ("fig4", "fig5")  #: figures of the model and the solver, the same for every realism


class Progress:
    """A one-line text progress bar on stderr: ``label [#####.....]  50 %``; on a stderr that is
    no terminal (a log file, a pipe) only the finished line, one per figure, without ``\\r``."""

    def __init__(self, label: str, enabled: bool = True, width: int = 30) -> None:
        self.label, self.enabled, self.width = label, enabled, width
        self._last = -1
        self._t0 = time.perf_counter()
        self._tty = sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        if pct == self._last or (pct < 100 and not self._tty):
            return
        self._last = pct
        if not self._tty:
            sys.stderr.write(f"{self.label:<8} done in {time.perf_counter() - self._t0:5.1f} s\n")
            sys.stderr.flush()
            return
        n = pct * self.width // 100
        dt = time.perf_counter() - self._t0
        sys.stderr.write(f"\r{self.label:<8} [{'#' * n}{'.' * (self.width - n)}] {pct:3d} % {dt:5.1f} s")
        if pct >= 100:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _write_rows(path: Path, rows: list[dict]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def _write_runs(path: Path, runs: dict[str, Trajectory], every: int = 1) -> Path:
    with path.open("w", newline="") as fh:
        fh.write("controller," + ",".join(CSV_COLUMNS) + "\n")
        for name, tr in runs.items():
            data = np.column_stack([tr.columns[c] for c in CSV_COLUMNS])[::every]
            for row in data:
                fh.write(name + "," + ",".join(f"{v:.8g}" for v in row) + "\n")
    return path


def _save(fig, path: Path) -> Path:  # noqa: ANN001
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _runs(reference: str, bar: Progress, realism: Realism, **kwargs) -> dict[str, Trajectory]:  # noqa: ANN003
    from fjmpc_lab.engine.controllers import CONTROLLERS
    from fjmpc_lab.runs.simulate import simulate

    out = {}
    for i, name in enumerate(CONTROLLERS):
        out[name] = simulate(name, reference, realism=realism, **kwargs)
        bar((i + 1) / len(CONTROLLERS))
    return out


def reproduce(which: str, out: Path, progress: bool = True, realism: str = "ideal") -> list[Path]:
    """Compute ``which`` (table2, fig4 … fig9 or all) and write PNG + CSV into ``out``
    (into ``out/<realism>/`` for a realism preset other than "ideal")."""
    from fjmpc_lab.analysis import figures
    from fjmpc_lab.engine.realism import make_realism

    if which not in WHICH + ("all", CLAIMS):
        raise ParameterError("which", "one of " + ", ".join(WHICH + ("all", CLAIMS)), which)
    if which == CLAIMS:
        return reproduce_claims(Path(out), progress)
    real = make_realism(realism)
    if not real.ideal and which in MODEL_ONLY:
        raise ParameterError(
            "which",
            "table2, fig6, fig7, fig8, fig9 or all with a realism other than ideal "
            f"({which} depends on the model and the solver only)",
            which,
        )
    out = Path(out) if real.ideal else Path(out) / realism
    out.mkdir(parents=True, exist_ok=True)
    todo: Iterable[str] = (
        (WHICH if real.ideal else tuple(w for w in WHICH if w not in MODEL_ONLY)) if which == "all" else (which,)
    )
    written: list[Path] = []
    chirp: dict[str, Trajectory] | None = None
    for name in todo:
        bar = Progress(name, progress)
        png, csv_path = out / f"{name}.png", out / f"{name}.csv"
        if name in ("table2", "fig8"):
            if chirp is None:
                chirp = _runs("chirp", bar, real)
            else:
                bar(1.0)
            if name == "table2":
                from fjmpc_lab.runs.compare import table_rows

                rows = table_rows(chirp)
                written += [_write_rows(csv_path, rows), _save(figures.plot_table2(rows), png)]
            else:
                written += [_write_runs(csv_path, chirp, every=5), _save(figures.plot_fig8(chirp), png)]
        elif name == "fig4":
            from fjmpc_lab.analysis.feasibility import feasibility_map

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # qpsolvers' dense→sparse conversion notes
                fm = feasibility_map(progress=bar)
            written += [_write_rows(csv_path, fm.rows()), _save(figures.plot_fig4(fm), png)]
        elif name == "fig5":
            from fjmpc_lab.analysis.validity import validity_map

            vm = validity_map(progress=bar)
            written += [_write_rows(csv_path, validity_rows(vm)), _save(figures.plot_fig5(vm), png)]
        else:
            runs = _experiment(name, bar, real)
            plot: Callable = getattr(figures, f"plot_{name}")
            written += [_write_runs(csv_path, runs), _save(plot(runs), png)]
        bar(1.0)  # its finished line, had the computation's last report fallen short of 100 %
    return written


def reproduce_claims(out: Path, progress: bool = True, readme: Path | None = None) -> list[Path]:
    """The paper's Sec. IV claims against both realism presets (``fjmpc_lab.analysis.claims``):
    ``claims.md`` (the README's tables) and ``claims.csv`` into ``out``; with ``readme``, also
    spliced into that file between its markers."""
    from fjmpc_lab.analysis import claims as cl

    if readme is not None:  # its markers checked before the runs
        try:
            cl.splice(readme.read_text(encoding="utf-8"), "")
        except (OSError, UnicodeDecodeError, ValueError):
            want = f"a UTF-8 file with the lines {cl.BEGIN} and {cl.END}"
            raise ParameterError("--readme", want, str(readme)) from None
    out.mkdir(parents=True, exist_ok=True)
    bar = Progress("claims", progress)
    rows = cl.claims(progress=bar)
    block = cl.markdown(rows, cl.stop_rows())
    bar(1.0)
    md = out / "claims.md"
    md.write_text(block + "\n", encoding="utf-8")
    csv_rows = [
        {"where": r.where, "claim": r.claim, "paper": r.paper, **dict(zip(cl.REALISMS, r.found, strict=True))}
        for r in rows
    ]
    written = [md, _write_rows(out / "claims.csv", csv_rows)]
    if readme is not None:
        readme.write_text(cl.splice(readme.read_text(encoding="utf-8"), block), encoding="utf-8")
        written.append(readme)
    return written


def reproduce_gap(out: Path, progress: bool = True, fit: bool = False) -> list[Path]:
    """The hardware gap (``fjmpc_lab.analysis.gap``): ``gap.md`` and ``gap.csv`` into ``out``, the
    stored fit's row and residuals with them; with ``fit``, the fit is run again first and
    written as ``fitted.json`` (copy it over ``fjmpc_lab/engine/fitted.json`` to make it the preset)."""
    import json

    from fjmpc_lab.analysis import gap

    out.mkdir(parents=True, exist_ok=True)
    bar = Progress("gap", progress)
    steps = len(gap.EFFECTS) + 6
    done = [0]

    def tick() -> None:
        done[0] += 1
        bar(min(done[0] / steps, 0.99))

    written = []
    if fit:
        f = out / "fitted.json"
        f.write_text(json.dumps(gap.fit().as_json(), indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
        written.append(f)
        stored = json.loads(f.read_text(encoding="utf-8"))
    else:
        stored = gap.load_fitted()
    rows = gap.table(progress=tick)
    md = out / "gap.md"
    md.write_text(gap.markdown(rows, stored), encoding="utf-8")
    csv_rows = [
        {"case": r.label, **{f"{c}_{w}": r.errors[c][i] for c in r.errors for i, w in enumerate(("pos", "vel"))}}
        | {"log_error_rms": r.cost}
        for r in rows
    ]
    written += [md, _write_rows(out / "gap.csv", csv_rows)]
    bar(1.0)
    return written


def reproduce_interaction(out: Path, progress: bool = True) -> list[Path]:
    """Sec. IV-C's interaction (``fjmpc_lab.analysis.interaction``) under both realism presets:
    ``interaction.md`` (the tables), ``interaction.csv`` and ``interaction.png`` into ``out``."""
    from fjmpc_lab.analysis import interaction as ia

    out.mkdir(parents=True, exist_ok=True)
    bar = Progress("interaction", progress)
    rows = ia.interaction(progress=bar)
    md = out / "interaction.md"
    md.write_text(ia.markdown(rows) + "\n", encoding="utf-8")
    written = [md, _write_rows(out / "interaction.csv", ia.csv_rows(rows))]
    written.append(ia.figure(rows, out / "interaction.png"))
    bar(1.0)
    return written


def _experiment(name: str, bar: Progress, realism: Realism) -> dict[str, Trajectory]:
    from fjmpc_lab.engine.disturbances import PendulumImpact

    if name == "fig6":
        return _runs("step", bar, realism)
    if name == "fig7":
        return _runs("septic", bar, realism)
    return _runs("hold", bar, realism, disturbance=PendulumImpact())


def validity_rows(vm) -> list[dict]:  # noqa: ANN001
    """One CSV row per grid point of a ``ValidityMap``."""
    rows = []
    for w, omega in enumerate(vm.omega_n):
        for g, gamma in enumerate(vm.gamma_rf):
            for k, K in enumerate(vm.K):
                rows.append(
                    {
                        "omega_n": float(omega),
                        "gamma_rf": float(gamma),
                        "K": float(K),
                        "mean_abs_error": float(vm.mean_abs_error[w, g, k]),
                        "invalid": bool(vm.invalid[w, g, k]),
                        "stable": bool(vm.stable[w, g, k]),
                        "separated": bool(vm.separated[w, g, k]),
                        "ratio": float(vm.ratio[w, g, k]),
                    }
                )
    return rows


__all__ = ["WHICH", "Progress", "reproduce", "validity_rows"]
