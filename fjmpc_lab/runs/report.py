"""The lab report: one self-contained HTML page of a comparison, and the command that reruns it.

``write_report(path, setup, runs)`` writes the setup (every joint parameter, each
controller's gains, reference, disturbance, realism and seed, safety, duration), the
metrics table (beside the paper's Table II on the chirp), the plots as embedded PNG images
(matplotlib, Agg, no display) in the registry's colours, the date, the package version and
the ``fjmpc-lab compare`` command line that reproduces the table. Nothing is fetched: no
scripts, styles or images from outside the file.

``command_argv(setup)`` is that command as a list of arguments: every setting that differs
from its default, floats written with ``repr`` so they parse back to the same bits; with
``repeat`` (the lab's report: its runs on the live reference, repeating past its duration) it
asks for ``--repeat``.

The tracking error is the lab's: e = q_d − q, plotted in mrad as in the lab's plots; the RMSE
figures (Table II's) are of e and ė in rad and rad/s.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime
import html
import io
import math
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fjmpc_lab.engine.controllers import CONTROLLERS, PRESETS
from fjmpc_lab.engine.controllers.registry import USES, color
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import REFERENCES
from fjmpc_lab.engine.safety import SafetyEnvelope
from fjmpc_lab.engine.scenario import GAIN_NAMES, MODEL_NAMES, Scenario
from fjmpc_lab.engine.specs import SPECS
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.compare import format_table, table_rows
from fjmpc_lab.runs.lockstep import Lockstep, Setup, run_setup
from fjmpc_lab.runs.trajectory import Trajectory

#: the scenario settings ``compare`` gives by its own flags or per controller (NAME.GAIN), not shared ``--set``
_NOT_SHARED = ("controller", "reference", "duration", "disturbance", *GAIN_NAMES)


def _text(value: Any) -> str:
    """A value as ``--set`` reads it back exactly (repr for floats, comma lists for weights)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple):
        return ",".join(_text(float(v)) for v in value)
    return str(value)


def _compared(setup: Setup, name: str) -> tuple[Scenario, Scenario]:
    """Controller ``name``'s run as a Scenario, and the defaults it is compared with: the same
    controller, reference and pendulum presence, every value its default (an unset amplitude: the
    reference's own, so that an amplitude equal to it is no change)."""
    own = getattr(REFERENCES[setup.reference](), "amplitude", None)
    sc = dataclasses.replace(setup.scenario(name), amplitude=own if setup.amplitude is None else setup.amplitude)
    base = Scenario(name, reference=setup.reference, amplitude=own)
    if setup.disturbance is not None:
        base = dataclasses.replace(base, disturbance=PendulumImpact())
    return sc, base


def command_argv(setup: Setup, repeat: bool = False) -> list[str]:
    """The ``fjmpc-lab compare`` arguments that rerun ``setup`` (without the program name);
    ``repeat``: on the lab's live reference, which repeats past its duration (``--repeat``)."""
    argv = ["compare"]
    if tuple(setup.controllers) != tuple(CONTROLLERS):
        argv += ["--controllers", ",".join(setup.controllers)]
    argv += ["--reference", setup.reference]
    if repeat:
        argv += ["--repeat"]
    if setup.duration is not None:
        argv += ["--duration", _text(float(setup.duration))]
    if setup.disturbance is not None:
        argv += ["--disturbance", "impact"]
    sc, base = _compared(setup, setup.controllers[0])  # the shared settings are every run's
    shared = {n: v for n, v in sc.changed(base).items() if n not in _NOT_SHARED}
    sets = [f"{k}={_text(v)}" for k, v in shared.items() if k in MODEL_NAMES]
    for name in setup.controllers:
        sc, base = _compared(setup, name)
        sets += [
            f"{name}.{k}={_text(v)}" for k, v in sc.changed(base).items() if k in GAIN_NAMES and k in USES[name]
        ]  # the gains it does not read change nothing
    sets += [f"{k}={_text(v)}" for k, v in shared.items() if k not in MODEL_NAMES]
    if sets:
        argv += ["--set", *sets]
    return argv


def live_words(reference: str, duration: float) -> str:
    """How the lab's live reference ``reference`` (of ``duration`` [s]) goes on past its duration."""
    if reference in ("step", "septic"):
        return f"out to its amplitude over {duration:g} s and back over the next {duration:g} s, repeating"
    if reference == "chirp":
        return f"up over {duration:g} s and back down over the next {duration:g} s, repeating"
    return "as the engine's (it runs on unchanged)"


def command_line(setup: Setup, repeat: bool = False) -> str:
    """``command_argv`` as one shell line, starting ``fjmpc-lab``."""
    return shlex.join(["fjmpc-lab", *command_argv(setup, repeat)])


# ---- plots ---------------------------------------------------------------------------------


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    FigureCanvasAgg(fig).print_png(buf)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _series_plot(runs: Mapping[str, Trajectory], what: str) -> Figure:
    fig = Figure(figsize=(9, 2.8), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    first = next(iter(runs.values()))
    if what == "q":
        longest = max(runs.values(), key=len)
        ax.plot(longest.t, longest.q_d, color="k", lw=0.9, ls="--", label="q_d", zorder=3)  # over the runs
    for name, tr in runs.items():
        # e = q_d − q in mrad: the lab's tracking-error plot, so the two read alike
        y = {"q": tr.q, "e": (tr.q_d - tr.q) * 1e3, "tau": tr.tau_m_cmd}[what]
        ax.plot(tr.t, y, color=color(name), lw=0.9, label=name)
        if tr.stop is not None and len(tr):
            ax.plot(tr.t[-1], y[-1], "x", color=color(name), ms=8)
    if what == "tau":
        for s in (-1, 1):
            ax.axhline(s * first.joint.tau_max, color="k", lw=0.8, ls=":")
    ax.set_xlabel("t [s]")
    ax.set_ylabel({"q": "link position q [rad]", "e": "error e = q_d − q [mrad]", "tau": "τ_m,cmd [N·m]"}[what])
    ax.legend(fontsize=7, ncol=6, loc="upper left")
    ax.grid(alpha=0.3)
    return fig


def _split_plot(runs: Mapping[str, Trajectory]) -> Figure:
    n = len(runs)
    fig = Figure(figsize=(9, 1.6 * n + 0.6), dpi=100, layout="constrained")
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for ax, (name, tr) in zip(axes, runs.items(), strict=True):
        ax.plot(tr.t, tr.tau_m_slow, color=color(name), lw=0.9, label=f"{name}: τ_m,slow")
        ax.plot(tr.t, tr.tau_m_fast, color=color(name), lw=0.7, ls=":", label=f"{name}: τ_m,fast")
        ax.set_ylabel("[N·m]")
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    return fig


def plots(runs: Mapping[str, Trajectory]) -> dict[str, str]:
    """The report's images as base64 PNG, by caption."""
    return {
        "Link position q and the reference q_d (× a safety stop)": _png(_series_plot(runs, "q")),
        "Tracking error e = q_d − q [mrad] (as in the lab's plot)": _png(_series_plot(runs, "e")),
        "Commanded torque τ_m,cmd against ±τ_max": _png(_series_plot(runs, "tau")),
        "Each run's slow/fast split: τ_m,slow and τ_m,fast": _png(_split_plot(runs)),
    }


# ---- the page ------------------------------------------------------------------------------

_STYLE = """
body { font-family: sans-serif; max-width: 60em; margin: 1em auto; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 2px 8px; text-align: right; }
th { background: #eee; } td.l, th.l { text-align: left; } td.nm { white-space: nowrap; }
pre { background: #f5f5f5; padding: 0.6em; overflow-x: auto; font-size: 0.85em; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; margin-right: 0.3em; vertical-align: middle; }
img { max-width: 100%; }
"""

_CSS_COLORS = {
    "tab:blue": "#1f77b4",
    "tab:orange": "#ff7f0e",
    "tab:green": "#2ca02c",
    "tab:red": "#d62728",
    "tab:purple": "#9467bd",
    "tab:brown": "#8c564b",
    "tab:pink": "#e377c2",
    "tab:gray": "#7f7f7f",
    "tab:olive": "#bcbd22",
    "tab:cyan": "#17becf",
}


def _e(x: Any) -> str:
    return html.escape(str(x))


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.6g}"
    if isinstance(v, tuple):
        return ", ".join(_fmt(float(w)) for w in v)
    return "–" if v is None else str(v)


def _param_table(title: str, rows: Sequence[tuple[str, Any, Any]], cls: str = "") -> str:
    """rows: (registry name, value, default); a value unlike its default is marked *."""
    out = [
        f"<h3>{_e(title)}</h3>",
        f'<table class="{cls}"><tr><th class="l">parameter</th><th class="l">name</th>'
        "<th>value</th><th class='l'>unit</th></tr>",
    ]
    for name, value, default in rows:
        spec = SPECS.get(name)
        label, unit = (spec.label, spec.unit) if spec else (name, "")
        mark = " *" if value != default else ""
        out.append(
            f'<tr><td class="l">{_e(label)}</td><td class="l"><code>{_e(name)}</code></td>'
            f'<td data-name="{_e(name)}">{_e(_fmt(value))}{mark}</td>'
            f'<td class="l">{_e(unit)}</td></tr>'
        )
    out.append("</table>")
    return "\n".join(out)


def _setup_html(setup: Setup) -> str:
    j = setup.joint
    parts = ["<h2>Setup</h2>", "<p>Values marked * differ from their defaults (the paper's joint, Table I).</p>"]
    parts.append(
        _param_table(
            "Joint (the model every controller is built on)",
            [(f.name, getattr(j, f.name), getattr(JointParams(), f.name)) for f in dataclasses.fields(j)],
            "joint",
        )
    )
    for name in setup.controllers:
        g, preset = setup.gains[name], PRESETS[name]
        used = [f.name for f in dataclasses.fields(g) if f.name in USES.get(name, GAIN_NAMES)]
        parts.append(
            _param_table(
                f"Controller {name}: gains (those it reads)",
                [(f, getattr(g, f), getattr(preset, f)) for f in used],
                "gains",
            )
        )
    ref = setup.make_reference()
    amp = getattr(ref, "amplitude", None)
    run_rows: list[tuple[str, Any, Any]] = [
        ("reference", setup.reference, setup.reference),
        ("amplitude", amp, getattr(REFERENCES[setup.reference](), "amplitude", None)),
        ("duration", float(setup.duration if setup.duration is not None else ref.duration), ref.duration),
        ("safety", setup.safety.enabled, True),
        ("dq_max", setup.safety.dq_max, SafetyEnvelope().dq_max),
        ("deflection_max", setup.safety.deflection_max, SafetyEnvelope().deflection_max),
    ]
    parts.append(_param_table("Reference, duration, safety envelope", run_rows, "run"))
    d = setup.disturbance
    if d is None:
        parts.append("<h3>Disturbance</h3><p>none</p>")
    else:
        parts.append(
            _param_table(
                "Disturbance: the pendulum impact",
                [(f.name, getattr(d, f.name), getattr(PendulumImpact(), f.name)) for f in dataclasses.fields(d)],
                "disturbance",
            )
        )
    default = Realism().settings()
    rows = [(k, v, default[k]) for k, v in setup.realism.settings().items()]
    parts.append(
        _param_table(
            "Realism: the true plant, the sensors, the seed, the impact model (plant values – are the model's)",
            rows,
            "realism",
        )
    )
    return "\n".join(parts)


def _metrics_html(rows: list[dict[str, Any]], runs: Mapping[str, Trajectory], paper: bool) -> str:
    head = ["controller", "pos RMSE [rad]", "vel RMSE [rad/s]", "peak |τ_m,cmd| [N·m]", "saturated [%]", "safety stop"]
    if paper:
        head += ["paper pos RMSE [rad]", "paper vel RMSE [rad/s]", "paper remark"]
    out = ['<table id="metrics"><tr>' + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for r in rows:
        name = r["controller"]
        stop = runs[name].stop
        stop_text = "–" if stop is None else f"{stop.t:.3f} s: {stop.reason}"
        swatch = f'<span class="swatch" style="background:{_CSS_COLORS.get(color(name), color(name))}"></span>'
        cells = [f'<td class="l nm" data-key="controller" data-value="{_e(name)}">{swatch}{_e(name)}</td>']
        for key, scale in (("pos_rmse", 1), ("vel_rmse", 1), ("max_abs_tau_m_cmd", 1), ("saturated_fraction", 100)):
            v = r[key]
            cells.append(f'<td data-key="{key}" data-value="{v!r}">{_e(_fmt(v * scale))}</td>')
        cells.append(f'<td class="l" data-key="stop" data-value="{_e(r["stop"])}">{_e(stop_text)}</td>')
        if paper:
            cells += [
                f"<td>{_e(_fmt(r['paper_pos_rmse']))}</td>",
                f"<td>{_e(_fmt(r['paper_vel_rmse']))}</td>",
                f'<td class="l">{_e(r["paper_remark"])}</td>',
            ]
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _timing_html(runs: Mapping[str, Trajectory]) -> str:
    out = [
        '<table id="timing"><tr><th class="l">controller</th><th>QP time median [µs]</th>'
        "<th>QP time max [µs]</th><th>deadline misses</th></tr>"
    ]
    for name, tr in runs.items():
        m = tr.metrics
        mx = float(np.max(tr.qp_solve_s)) if tr.has_qp and len(tr) else math.nan
        out.append(
            f'<tr><td class="l">{_e(name)}</td><td>{_e(_fmt(m["qp_solve_median_s"] * 1e6))}</td>'
            f"<td>{_e(_fmt(mx * 1e6))}</td><td>{m['qp_deadline_misses']}</td></tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def render(
    setup: Setup,
    runs: Mapping[str, Trajectory],
    *,
    csv_files: Sequence[str] = (),
    changes: Sequence[tuple[float, str]] = (),
    now: datetime.datetime | None = None,
    repeat: bool = False,
    clock: float | None = None,
    rerun: bool = False,
) -> str:
    """The report's HTML for the runs of ``setup`` (one Trajectory per controller, by name).

    Args:
        csv_files: the CSV files written beside it, listed at its end.
        changes: settings changed during the runs, as (t [s], what) (``Lockstep.changes``); the
            command then reruns the setup as it was at the end, and the report says so.
        now: the date to print (the current UTC time if None).
        repeat: the runs are on the lab's live reference, repeating past its duration (the
            command asks for ``--repeat``).
        clock: the lab's clock when the report was asked for [s]; if past the runs' end (a
            report reruns at most its first minute) the report says its table covers less.
        rerun: ``runs`` are the setup of the end rerun from t = 0 (the lab's report), not the
            runs the changes happened in: the command gives this table, the live runs differed.
    """
    from fjmpc_lab.version import __version__

    rows = table_rows(dict(runs))
    paper = setup.reference == "chirp"
    stamp = (now or datetime.datetime.now(datetime.UTC)).strftime("%Y-%m-%d %H:%M:%S %Z")
    cmd = command_line(setup, repeat)
    ref = setup.make_reference()
    end = float(setup.duration if setup.duration is not None else ref.duration)
    title = f"fjmpc-lab report: {', '.join(setup.controllers)} on the {setup.reference}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f'<p>Written <span id="date">{_e(stamp)}</span> by fjmpc_lab <span id="version">{_e(__version__)}</span>. '
        "A simulation of the flexible joint of Iskandar et al. (RA-L 2022); the paper's figures are hardware.</p>",
        "<h2>Rerun</h2><p>This command reproduces the metrics table below:</p>",
        f'<pre id="command">{_e(cmd)}</pre>',
    ]
    if clock is not None and clock > end + setup.joint.Ts / 2:
        parts.append(
            f'<p id="clock">The lab\'s clock stood at t = {clock:.3f} s: a report reruns at most the first '
            f"{end:g} s, so the lab's live ranking, over all {clock:.3f} s, differs from this table.</p>"
        )
    if changes:
        what = "; ".join(f"{what} at t = {t:.3f} s" for t, what in changes)
        parts.append(
            f'<p id="changes">Changed during the live runs: {_e(what)}. These runs have the settings of the '
            "end from t = 0, as the command does, so the lab's live ranking differs from this table.</p>"
            if rerun
            else f'<p id="changes">Changed during the runs: {_e(what)}. The command runs the settings of the '
            "end from the start, so its table differs from this one.</p>"
        )
    parts += [
        "<h2>Metrics</h2>",
        f'<p id="window">Each run from rest at t = 0 to t = {end:g} s (to its safety stop, if one tripped)'
        + (f", on the reference as the lab runs it: {live_words(setup.reference, ref.duration)}" if repeat else "")
        + ". The RMSEs are of the tracking error e = q_d − q [rad] and ė = q̇_d − q̇ [rad/s]; the plots "
        "show e in mrad, as the lab does. Ours: simulation"
        + ("; paper: the hardware's Table II (chirp 0 → 4 Hz, 20 s)." if paper else ".")
        + "</p>",
        _metrics_html(rows, runs, paper),
        "<p>The same table as <code>fjmpc-lab compare</code> prints it:</p>",
        f'<pre id="table">{_e(format_table(rows))}</pre>',
        "<h3>QP time on the machine that wrote this report (not reproduced by the command)</h3>",
        _timing_html(runs),
        "<h2>Plots</h2>",
    ]
    for caption, data in plots(runs).items():
        parts.append(
            f'<figure><img alt="{_e(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>"
        )
    parts.append(_setup_html(setup))
    if csv_files:
        parts.append("<h2>CSV files</h2><ul>" + "".join(f"<li><code>{_e(f)}</code></li>" for f in csv_files) + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(
    path: str | Path,
    setup: Setup,
    runs: Mapping[str, Trajectory],
    *,
    csv_files: Sequence[str] = (),
    changes: Sequence[tuple[float, str]] = (),
    repeat: bool = False,
) -> Path:
    """Write ``render(setup, runs, ...)`` to ``path`` (UTF-8); returns the path."""
    p = Path(path)
    p.write_text(render(setup, runs, csv_files=csv_files, changes=changes, repeat=repeat), encoding="utf-8")
    return p


def report_lockstep(
    path: str | Path,
    lockstep: Lockstep,
    *,
    csv_dir: str | Path | None = None,
    reference: str | None = None,
    amplitude: float | None = None,
) -> Path:
    """The report of a ``Lockstep`` so far (what the lab's button writes), CSVs in ``csv_dir`` if given.

    The runs are the lockstep's kept blocks; without them (``keep=False``, the lab) the setup is
    run again headless from t = 0 to the clock's time, which gives the same runs when no
    setting changed on the way (``Lockstep.changes`` empty; else ParameterError).

    Args:
        reference, amplitude: the reference's registered name and amplitude [rad], for a
            reference object that is not a registered one (``Lockstep.setup``).
    """
    setup = lockstep.setup(reference=reference, amplitude=amplitude)
    if lockstep.keep:
        runs = lockstep.trajectories()
    elif lockstep.changes:
        raise ParameterError("keep", "true for a report of runs whose settings changed on the way")
    else:
        runs = run_setup(setup).trajectories()
    written: list[str] = []
    if csv_dir is not None:
        d = Path(csv_dir)
        d.mkdir(parents=True, exist_ok=True)
        written = [str(tr.to_csv(d / f"{setup.reference}_{name}.csv")) for name, tr in runs.items()]
    return write_report(path, setup, runs, csv_files=written, changes=lockstep.changes)


__all__ = [
    "command_argv",
    "command_line",
    "live_words",
    "plots",
    "render",
    "report_lockstep",
    "write_report",
]
