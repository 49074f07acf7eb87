"""The ``fjmpc-lab`` command: serve | run | compare | reproduce | bench | sweep | lessons.

Every bad argument is refused before anything runs, with one line naming the parameter
and what is allowed, and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from fjmpc_lab.engine.controllers import CONTROLLERS, MPCFast
from fjmpc_lab.engine.controllers.registry import USES
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.engine.realism import REALISM, Realism
from fjmpc_lab.engine.references import REFERENCES
from fjmpc_lab.engine.scenario import GROUPS, Scenario, check_names
from fjmpc_lab.engine.scenario import NAMES as SCENARIO_NAMES
from fjmpc_lab.engine.specs import SPECS, check, describe, parse_value
from fjmpc_lab.errors import FjmpcLabError, ParameterError

#: what ``--set NAME=VALUE`` takes: every scenario setting but those with their own flag
#: (the joint, the gains, the reference's amplitude, the safety envelope, the pendulum, the
#: realism's entries after the ``--realism`` preset); each checked by its registry spec
FLAGS = ("controller", "reference", "duration", "disturbance", "realism")
SETTABLE = tuple(n for n in SCENARIO_NAMES if n not in FLAGS)
LECTURER_ENV = "FJMPC_LAB_LECTURER_CODE"  #: the lecturer code without putting it on the command line (ps)
JOIN_ENV = "FJMPC_LAB_JOIN_CODE"  #: the join code, likewise

#: ``--set``'s groups, in the order the help lists them (the scenario's groups)
_SET_GROUPS = (
    ("model", "the joint, the model every controller is built on (eqs. 1-2, Table I)"),
    ("gains", "the controller's gains (Table I)"),
    ("reference", "the reference"),
    ("safety", "the safety envelope"),
    ("disturbance", "the pendulum impact (with --disturbance impact)"),
    ("realism", "the true plant and sensors (after the --realism preset; plant.* default to the model's)"),
)


def _allowed(name: str) -> str:
    """What ``--set NAME=`` takes, with its unit (the registry's words)."""
    spec = SPECS[name]
    if name == "solver":  # its options are the backends installed here: importing them is slow
        return "daqp, osqp, qpoases or qpsolvers:NAME (those installed here)"
    text = describe(spec)
    if spec.kind == "weights":
        text = text.replace("a list of numbers", "a comma list of numbers")
    return text + (" steps" if spec.unit == "steps" else "")


def set_list(note: str = "") -> str:
    """Every ``--set`` name, grouped, sorted within its group, one a line with its range and unit
    (``note``: a line more under the heading)."""
    lines = ["NAME=VALUE for --set (true/false also as on/off, yes/no; weights as comma lists, e.g. Q_y=1,5e-3):"]
    lines += [f"  {note}"] if note else []
    for group, title in _SET_GROUPS:
        names = sorted((n for n in GROUPS[group] if n in SETTABLE), key=str.casefold)
        if not names:
            continue
        lines.append(f"  {title}:")
        width = max(len(n) for n in names)
        lines += [f"    {n:<{width}}  {SPECS[n].label}: {_allowed(n)}" for n in names]
    return "\n".join(lines)


SET_HELP = "NAME=VALUE: a setting by its registry name, checked against its range (every name: see the list below)"

REALISM_HELP = (
    "the plant and sensors: " + " or ".join(REALISM) + " (default ideal: the plant is the model, "
    "sensors exact); --set overrides single entries after the preset"
)

EXAMPLES = """examples:
  fjmpc-lab serve                                   # open http://127.0.0.1:8080
  fjmpc-lab lessons check my_lessons/               # validate a lecturer's lesson files
  fjmpc-lab run --controller mpc-fast --reference chirp --out chirp.csv
  fjmpc-lab run --controller sp --reference step --set K=1000 gamma_rf=4
  fjmpc-lab run --controller mpc-full --reference hold --disturbance impact
  fjmpc-lab run --controller sp --reference chirp --set plant.K=290 plant.coulomb=2 sensor.tau_noise=0.1
  fjmpc-lab compare --reference chirp               # Table II, ours beside the paper's
  fjmpc-lab compare --reference chirp --realism hardware
  fjmpc-lab compare --controllers sp,mpc-fast --set sp.gamma_rf=3 --report report.html  # a lab report
  fjmpc-lab reproduce all --out out/                # Table II, Figs. 4-9 as PNG + CSV
  fjmpc-lab bench --sessions 1,10,30
  fjmpc-lab sweep study.toml --out study/           # a parameter study on a local Dask cluster
"""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"fjmpc-lab: error: {message} (see {self.prog} --help)\n")


def _parse_sets(items: list[str]) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError("--set", "NAME=VALUE", item)
        try:
            check_names((name,), SETTABLE)
        except ParameterError as e:
            raise ParameterError("--set", f"NAME=VALUE with NAME {e.allowed}", name) from None
        value = parse_value(name, text)
        # a choice's options are known where it is used (solvers where the QP is built)
        values[name] = value if SPECS[name].kind == "choice" else check(name, value)
    return values


def _scenario(
    a: argparse.Namespace, controller: str, sets: dict[str, Any], own: dict[str, Any] | None = None
) -> Scenario:
    """The scenario of the command's flags and ``--set`` values, then ``own`` gains (compare's NAME.GAIN)."""
    flags = {"controller": controller, "reference": a.reference, "duration": a.duration, "realism": a.realism}
    flags["disturbance"] = "none" if a.disturbance is None else a.disturbance  # checked by its spec
    return Scenario.from_settings({**sets, **(own or {}), **flags})


def _describe_realism(r: Realism) -> str:
    changed = {k: v for k, v in r.settings().items() if v != Realism().settings()[k]}
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in changed.items()) or "ideal"


def _check_out(path: str | None, is_dir: bool = False, flag: str = "--out") -> Path | None:
    """The output path, checked writable *before* anything runs (ParameterError if not)."""
    if path is None:
        return None
    if not path.strip():
        raise ParameterError(flag, "a directory" if is_dir else "a file path", path)
    p = Path(path)
    try:
        if is_dir:
            if p.exists() and not p.is_dir():
                raise ParameterError(flag, "a directory (this is a file)", path)
            p.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=p):
                pass
            return p
        if p.is_dir():
            raise ParameterError(flag, "a file path (this is a directory)", path)
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as exc:
        raise ParameterError(
            flag, "a writable " + ("directory" if is_dir else "file path"), f"{path}: {exc.strerror}"
        ) from None
    return p


#: each metric's unit, as ``fjmpc-lab run`` prints it
METRIC_UNITS = {
    "pos_rmse": "rad",
    "vel_rmse": "rad/s",
    "max_abs_tau_m_cmd": "N·m",
    "settling_time_s": "s",
    "overshoot_pct": "%",
    "qp_solve_median_s": "s",
    "qp_solve_p99_s": "s",
    "safety_stop_t": "s",
}


def _metric_text(k: str, v: Any, m: dict[str, Any]) -> str:
    """One metric's value and unit; a NaN, which means "does not apply" here, in words."""
    if not (isinstance(v, float) and math.isnan(v)):
        text = f"{v:.6g}" if isinstance(v, float) else str(v)
        return f"{text} {METRIC_UNITS.get(k, '')}".rstrip()
    no_final = isinstance(m.get("overshoot_pct"), float) and math.isnan(m["overshoot_pct"])
    final = "– (the reference has no final value)"
    words = {
        # NaN settling: the run ends outside the 2 % band, or the reference has no final value
        "settling_time_s": final if no_final else "not settled (outside 2 % at the end)",
        "overshoot_pct": final,
        "qp_solve_median_s": "– (no QP)",
        "qp_solve_p99_s": "– (no QP)",
        "safety_stop_t": "none",
    }
    return words.get(k, "nan")


def _print_metrics(m: dict[str, Any]) -> None:
    for k, v in m.items():
        print(f"  {k:<20} {_metric_text(k, v, m)}")


def _robot(a: argparse.Namespace) -> bool:
    """True for an arm (``--robot arm-N``: the arm's path in ``cli_arm``); the joint otherwise."""
    if a.robot == "joint":
        if a.urdf is not None:
            raise ParameterError("--urdf", "given with --robot arm-1, arm-2 or arm-3 (the joint has no URDF)", a.urdf)
        return False
    from fjmpc_lab.engine.arm import robot

    robot(a.robot)  # an unknown robot: one line naming --robot's values
    return True


def cmd_run(a: argparse.Namespace) -> int:
    from fjmpc_lab.runs.simulate import simulate

    if _robot(a):
        from fjmpc_lab.cli_arm import run_arm

        return run_arm(a, _check_out)
    sc = _scenario(a, a.controller, _parse_sets(a.set))
    ctrl = sc.make_controller()
    real = sc.realism
    out = _check_out(a.out)
    tr = simulate(
        ctrl, sc.make_reference(), duration=sc.duration, disturbance=sc.disturbance, safety=sc.safety, realism=real
    )
    print(f"{ctrl.name} on {a.reference}: {len(tr)} steps, {len(tr) * ctrl.joint.Ts:g} s simulated")
    if not real.ideal:
        print(f"  realism: {_describe_realism(real)}")
    if tr.stop:
        print(f"  SAFETY STOP at t = {tr.stop.t:.3f} s: {tr.stop.reason}")
    _print_metrics(tr.metrics)
    if out:
        tr.to_csv(out)
        print(f"wrote {out}")
    return 0


def _compared(text: str | None) -> tuple[str, ...]:
    """The controllers of ``--controllers a,b`` (2 to 5 distinct registered ones); every one if None."""
    if text is None:
        return tuple(CONTROLLERS)
    from fjmpc_lab.runs.lockstep import check_controllers

    return check_controllers([n.strip() for n in text.split(",")])


def _own_sets(items: list[str], names: tuple[str, ...]) -> tuple[list[str], dict[str, dict[str, Any]]]:
    """``--set`` items split into the shared ones and each compared controller's ``CONTROLLER.GAIN=VALUE``."""
    shared: list[str] = []
    own: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        prefix, dot, gain = key.strip().partition(".")
        if not dot or prefix not in CONTROLLERS:
            shared.append(item)
            continue
        if prefix not in names:
            raise ParameterError(
                "--set", "CONTROLLER.GAIN=VALUE with CONTROLLER one of the compared " + ", ".join(names), key.strip()
            )
        uses = [f.name for f in dataclasses.fields(Gains) if f.name in USES[prefix]]  # in Table I's order
        if gain not in uses or not sep:
            raise ParameterError("--set", f"{prefix}.GAIN=VALUE with GAIN one of " + ", ".join(uses), item)
        value = parse_value(gain, text)
        own.setdefault(prefix, {})[gain] = value if SPECS[gain].kind == "choice" else check(gain, value)
    return shared, own


def cmd_compare(a: argparse.Namespace) -> int:
    from fjmpc_lab.runs.compare import format_table, table_rows
    from fjmpc_lab.runs.lockstep import Lockstep, Setup
    from fjmpc_lab.runs.simulate import _as_int_steps, simulate

    if _robot(a):
        from fjmpc_lab.cli_arm import compare_arm

        return compare_arm(a, _check_out)
    names = _compared(a.controllers)
    shared, own = _own_sets(a.set, names)
    sets = _parse_sets(shared)
    scenarios = {name: _scenario(a, name, sets, own.get(name)) for name in names}  # validate all before running
    ctrls = {name: sc.make_controller() for name, sc in scenarios.items()}
    sc = next(iter(scenarios.values()))  # the shared settings: every scenario's but the gains
    ref, real, dist, safety, joint = sc.make_reference(), sc.realism, sc.disturbance, sc.safety, sc.model
    steps = _as_int_steps(ref.duration if a.duration is None else a.duration, joint.Ts)
    out = _check_out(a.out, is_dir=True)
    report = _check_out(a.report, flag="--report")
    if a.repeat:  # the lab's compare mode headless: on its live reference, in lockstep
        from fjmpc_lab.runs.report import live_words
        from fjmpc_lab.session.compare_runs import live_runs

        runs = live_runs(Setup.of(names, sc, {k: c.gains for k, c in ctrls.items()}), steps)
        print(
            f"{', '.join(names)} in lockstep on the {a.reference} reference as the lab runs it: "
            f"{live_words(a.reference, ref.duration)} (ours: simulation; paper: hardware, Table II)"
        )
    elif a.controllers is None:  # every registered controller, one run after the other
        runs = {
            n: simulate(c, ref, duration=a.duration, disturbance=dist, safety=safety, realism=real)
            for n, c in ctrls.items()
        }
        print(f"All controllers on the {a.reference} reference (ours: simulation; paper: hardware, Table II)")
    else:
        ls = Lockstep(
            names,
            gains={k: c.gains for k, c in ctrls.items()},
            joint=joint,
            reference=ref,
            disturbance=dist,
            realism=real,
            safety=safety,
        )
        ls.advance(steps)
        runs = ls.trajectories()
        print(
            f"{', '.join(names)} in lockstep on the {a.reference} reference (ours: simulation; paper: hardware, "
            "Table II)"
        )
    print(f"Realism: {_describe_realism(real)}")
    if dist is not None:
        print(f"Disturbance: {dist.describe()}")
    print()
    print(format_table(table_rows(runs)))
    written: list[str] = []
    if out:
        out.mkdir(parents=True, exist_ok=True)
        for name, tr in runs.items():
            written.append(str(tr.to_csv(out / f"{a.reference}_{name}.csv")))
        print(f"\nwrote {len(runs)} CSV files to {out}")
    if report:
        from fjmpc_lab.runs.report import write_report

        setup = Setup.of(names, sc, {k: c.gains for k, c in ctrls.items()})
        write_report(report, setup, runs, csv_files=written, repeat=a.repeat)
        print(f"wrote {report}")
    return 0


def cmd_serve(a: argparse.Namespace) -> int:
    if not 0 <= a.port <= 65535:
        raise ParameterError("--port", "an integer in [0, 65535]", a.port)
    from_env = a.lecturer_code is None
    code = (os.environ.get(LECTURER_ENV) or None) if from_env else a.lecturer_code
    if code is not None:  # checked before anything starts
        from fjmpc_lab.app.infra.classroom import check_code

        check_code(code, f"${LECTURER_ENV}" if from_env else "--lecturer-code")
    if a.lessons is not None:  # read and checked once, before serving; every tab gets these (lab_lessons)
        from fjmpc_lab.lessons import use_lessons_dir

        n = len(use_lessons_dir(a.lessons))
        print(
            f"fjmpc-lab: {n} lessons, the shipped ones and those in {a.lessons} (read now: a file changed later "
            "takes effect at the next start)"
        )
    from fjmpc_lab.app.server import serve

    if a.status_port is not None and not (1 <= a.status_port <= 65535 and a.status_port != a.port):
        raise ParameterError("--status-port", f"an integer in [1, 65535], not --port ({a.port})", a.status_port)
    join = a.join_code if a.join_code is not None else (os.environ.get(JOIN_ENV) or None)
    serve(
        host=a.host,
        port=a.port,
        lecturer_code=code,
        join_code=join,
        open_network=a.open,
        max_sessions=a.max_sessions,
        max_per_address=a.max_per_address,
        certfile=a.certfile,
        keyfile=a.keyfile,
        idle_minutes=a.idle_minutes,
        status_port=a.status_port,
    )
    return 0


def cmd_lessons(a: argparse.Namespace) -> int:
    from fjmpc_lab.lessons import LessonError, check_setups, load_lessons, run_lesson

    lessons = load_lessons(a.dir)  # every file checked; the first bad one raises its one-line error
    if a.action == "list":
        for les in lessons:
            print(f"{les.id:<24} {len(les.steps)} steps  {les.title}  [{les.paper}]")
        return 0
    check_setups(lessons)  # every step's setup applied to a lab session: combinations the lab refuses
    if a.run:
        for les in lessons:
            for st, x, v in run_lesson(les):
                if not v.correct:
                    raise LessonError(
                        f"{les.path.name}: step {st.number}: prediction.answer",
                        f"the lesson says {st.prediction.answer!r}, the simulation shows "
                        f"{v.right_answer!r} (measured {x!r})",
                    )
    steps = sum(len(les.steps) for les in lessons)
    done = ", each run to its check gives the lesson's answer" if a.run else ""
    print(f"{len(lessons)} lessons, {steps} steps: valid{done}")
    return 0


def cmd_reproduce(a: argparse.Namespace) -> int:
    from fjmpc_lab.analysis.reproduce import reproduce

    if a.which == "arm":  # the arm's table and QP figure: the model and the solver, ideal only
        if a.realism != "ideal":
            raise ParameterError("--realism", "ideal with reproduce arm (the arm's plant is its model)", a.realism)
        from fjmpc_lab.analysis.arm_reproduce import reproduce_arm

        out = _check_out(a.out, is_dir=True)
        assert out is not None
        for p in reproduce_arm(out, progress=not a.quiet):
            print(f"wrote {p}")
        return 0
    out = _check_out(a.out, is_dir=True)
    assert out is not None
    out.mkdir(parents=True, exist_ok=True)
    if a.readme is not None and a.which != "claims":
        raise ParameterError("--readme", "only with 'reproduce claims'", a.readme)
    if a.fit and a.which != "gap":
        raise ParameterError("--fit", "only with 'reproduce gap'", True)
    if a.which == "gap":
        from fjmpc_lab.analysis.reproduce import reproduce_gap

        paths = reproduce_gap(out, progress=not a.quiet, fit=a.fit)
    elif a.which == "interaction":
        from fjmpc_lab.analysis.reproduce import reproduce_interaction

        paths = reproduce_interaction(out, progress=not a.quiet)
    elif a.which == "claims":
        from fjmpc_lab.analysis.reproduce import reproduce_claims

        readme = _check_out(a.readme, flag="--readme")
        paths = reproduce_claims(out, progress=not a.quiet, readme=readme)
    else:
        paths = reproduce(a.which, out, progress=not a.quiet, realism=check("realism", a.realism))
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_bench(a: argparse.Namespace) -> int:
    from fjmpc_lab.devtools import bench

    if a.compare and not a.sessions:  # it only says what each session of --sessions runs
        raise ParameterError(
            "--compare", "given with --sessions N,N,... (it makes each session compare all five controllers)"
        )
    if not 1 <= a.repeats <= 100:
        raise ParameterError("--repeats", "an integer in [1, 100]", a.repeats)
    if not 1.0 <= a.session_seconds <= 600.0:
        raise ParameterError("--session-seconds", "a number in [1, 600]", a.session_seconds)
    if a.robot is not None and a.robot != "joint":  # the arm's benchmark
        from fjmpc_lab.engine.arm import robot

        robot(a.robot)
        if a.sessions:  # lab sessions of an arm in one server (the arm's own table)
            from fjmpc_lab.devtools.bench_arm_sessions import bench_arm_sessions, format_arm_sessions
            from fjmpc_lab.session.arm_session import ARM_ROBOTS

            if a.robot not in ARM_ROBOTS:
                raise ParameterError("--robot", "one of " + ", ".join(ARM_ROBOTS) + " with --sessions", a.robot)
            print(format_arm_sessions([bench_arm_sessions(n, a.session_seconds, a.robot) for n in a.sessions]))
            return 0
        else:
            from fjmpc_lab.devtools.bench_arm import arm_report

            print(arm_report(a.robot, repeats=a.repeats))
            return 0
    if a.batch is not None:  # the batch and sweep benchmark alone
        from fjmpc_lab.devtools.bench_batch import batch_speed, format_batch, sweep_scaling

        if not 16 <= a.batch <= 20_000:
            raise ParameterError("--batch", "an integer in [16, 20000]", a.batch)
        scaling = sweep_scaling(a.batch)  # first: a local cluster that cannot start fails at once, in one line
        print(format_batch([batch_speed(a.batch, spread=0.0), batch_speed(a.batch)], scaling))
        return 0
    if a.fairness is not None:  # the bystander benchmark alone
        from fjmpc_lab.devtools.bench_fairness import CASES, bench_fairness, format_fairness

        cases = ["none", *CASES] if a.fairness == "all" else ["none", *a.fairness.split(",")]
        for c in cases[1:]:
            if c not in CASES:
                raise ParameterError("--fairness", "all, or cases among " + ", ".join(CASES), c[:40])
        print(format_fairness([bench_fairness(c, a.session_seconds) for c in cases]))
        return 0
    if a.flood is not None:  # the flood and churn bystander benchmark alone
        from fjmpc_lab.devtools.bench_flood import CASES as FLOOD_CASES
        from fjmpc_lab.devtools.bench_flood import bench_flood, format_flood

        picked = list(FLOOD_CASES) if a.flood == "all" else a.flood.split(",")
        for c in picked:
            if c not in FLOOD_CASES:
                raise ParameterError("--flood", "all, or cases among " + ", ".join(FLOOD_CASES), c[:40])
        print(format_flood([bench_flood(c) for c in picked]))
        return 0
    if a.klass is not None:  # the class benchmark alone (it takes minutes)
        _bench_class(a)
        return 0
    loop = bench.loop_speed(MPCFast.name, "chirp", repeats=a.repeats)
    cli = bench.cli_run_speed(MPCFast.name, "chirp", repeats=a.repeats)
    others = bench.all_controllers("chirp")
    qp = bench.qp_times()
    print(bench.format_report(loop, qp, others, cli))
    print(f"\nRealism, {MPCFast.name} on the chirp (one run each, best of 2):")
    for row in bench.realism_cost(MPCFast.name, "chirp"):
        print(f"  {row['realism']:<30} {row['us_per_step']:7.1f} µs/step")
    lk = bench.lockstep_cost("chirp")
    print(
        f"\nLockstep ({', '.join(lk['controllers'])} on the chirp, {lk['chunk']} steps a call as a lab tick at 1x): "
        f"{lk['lockstep_us_per_clock_step']:.1f} µs per clock step, {lk['lockstep_us_per_run_step']:.1f} µs per "
        f"run-step; the runs alone in the same chunks {lk['alone_us_per_run_step']:.1f} µs, whole runs "
        f"{lk['simulate_us_per_run_step']:.1f} µs per run-step"
    )
    f5 = bench.fig5_map()
    print(
        f"\nFig. 5 SP validity map: {f5['points']} grid points x 5 s at 1 kHz in one batch: "
        f"{f5['wall_s']:.2f} s ({f5['steps_per_s'] / 1e6:.1f} M joint-steps/s)"
    )
    if a.sessions:
        from fjmpc_lab.devtools.bench import bench_sessions

        what = "each comparing all five controllers in lockstep" if a.compare else "MPC-fast, N_P=50, N_C=5"
        print(f"\nLab sessions in one server ({what}, 1 kHz at 1x, plots and scene streaming):")
        print(
            f"  {'sessions':>8} {'RTF min':>8} {'RTF mean':>9} {'plots Hz':>9} {'scene Hz':>9} {'ticks':>6}"
            f" {'server':>7} {'stepping':>9} {'frames':>7} {'batched':>8}"
        )
        for n in a.sessions:
            r = bench_sessions(n, a.session_seconds, compare=a.compare)
            per_s = 1.0 / r["seconds"]  # CPU seconds per wall second
            print(
                f"  {n:>8} {r['rtf_min']:>8.3f} {r['rtf_mean']:>9.3f} {r['plot_hz_min']:>9.1f}"
                f" {r['scene_hz_min']:>9.1f} {r['loop_busy'] * 100:>5.0f}% {r['cpu_s'] * per_s:>7.2f}"
                f" {r['loop_cpu_sim_s'] * per_s:>9.2f} {r['loop_cpu_ui_s'] * per_s:>7.2f} {r['batched'] * 100:>7.0f}%"
            )
        print(
            "  (plots, scene: the slowest session's rates, at most 24 and 36 Hz; ticks: share of the time the loop's"
            " ticks took, the event loop sends the frames in the rest; server: the process's cores; stepping,"
            " frames: CPU seconds per second of the ticks; batched: steps taken in batches)"
        )
    return 0


def _session_counts(text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError("a comma list of integers, e.g. 1,10,30") from None
    if not all(1 <= n <= 100 for n in counts):
        raise argparse.ArgumentTypeError("session counts in [1, 100]")
    return counts


def _bench_class(a: argparse.Namespace) -> None:
    from fjmpc_lab.devtools.bench import bench_class

    if not 1 <= a.klass <= 50:
        raise ParameterError("--class", "an integer in [1, 50]", a.klass)
    if not 10.0 <= a.class_seconds <= 3600.0:
        raise ParameterError("--class-seconds", "a number in [10, 3600]", a.class_seconds)
    r = bench_class(a.klass, 50, a.class_seconds)
    print(
        f"\nA class: {r['steady']} tabs open while {r['churn']} are opened and closed in a loop, "
        f"{r['seconds']:g} s ({r['tabs_opened']} tabs opened and closed):"
    )
    print(
        f"  steady tabs: RTF min {r['rtf_min']:.3f}, worst step {r['worst_step_ms']:.2f} ms, "
        f"{r['deadline_misses']} missed 1 ms deadlines"
    )
    each = ", ".join(f"{v:.0f}" for v in r["rss_each_minute_mb"])
    print(
        f"  server RSS: start {r['rss_start_mb']:.0f} MB, each minute [{each}] MB, peak {r['rss_peak_mb']:.0f} MB, "
        f"after the class left {r['rss_end_mb']:.0f} MB; tabs left besides the steady ones: {r['labs_left']}"
    )
    from fjmpc_lab.devtools.bench_tabs import flood_delay, format_tabs, tabs_opened_and_closed

    print(format_tabs(tabs_opened_and_closed(200), flood_delay()))


def cmd_sweep(a: argparse.Namespace) -> int:
    from fjmpc_lab.runs.sweep import SweepInterrupted, check_dir, check_scheduler, load_spec, run_sweep

    spec = load_spec(a.spec)  # the whole spec checked before anything runs
    check_scheduler(a.scheduler)
    check_dir(Path(a.out), spec)  # a folder of the user's is refused before anything is written into it
    out = _check_out(a.out, is_dir=True)
    assert out is not None
    try:
        r = run_sweep(
            spec, out, scheduler=a.scheduler, workers=a.workers, chunk=a.chunk, csv=a.csv, progress=not a.quiet
        )
    except SweepInterrupted as e:
        print(f"fjmpc-lab: {e}", file=sys.stderr)
        return 130
    print(f"{r.rows} runs ({r.computed} computed now) in {r.seconds:.1f} s: {r.path}")
    if r.note:
        print(f"  {r.note}")
    return 0


ROBOT_HELP = (
    "joint (default: the paper's single joint), or an arm of flexible joints: arm-1, arm-2, arm-3; on an arm, "
    "--set takes K, B, tau_max, d_theta, amplitude, offset (NAME=v for every joint, NAME=v1,v2,... one each, "
    "NAME.i=v for joint i), the reference's T, t0, f0, f1, frequency, and the gains"
)


def _robot_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="joint", metavar="ROBOT", help=ROBOT_HELP)
    p.add_argument("--urdf", default=None, metavar="FILE", help="with --robot arm-N: another URDF for its links")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="fjmpc-lab",
        description="MPC at the two time scales of a flexible joint: lab, simulation, paper reproduction.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("serve", help="start the browser lab (viser) on 127.0.0.1")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 picks a free one)")
    s.add_argument("--lessons", default=None, metavar="DIR", help="also offer the lessons in DIR (*.toml)")
    s.add_argument(
        "--lecturer-code",
        default=None,
        metavar="CODE",
        help=f"the code that makes a tab the lecturer's (8-64 characters, not all digits; default "
        f"${LECTURER_ENV}, else a random one, printed at start)",
    )
    s.add_argument(
        "--status-port",
        type=int,
        default=None,
        metavar="N",
        help="also serve the operator's status page (sessions, their real-time factors, the busiest tabs, "
        "memory) at http://127.0.0.1:N/ (this machine only; /status.json for scripts)",
    )
    net = s.add_argument_group("a class on a network (see the README)")
    net.add_argument(
        "--join-code",
        default=None,
        metavar="CODE",
        help=f"the code a browser needs to open the lab (8-64 characters, or `random`; default ${JOIN_ENV}); "
        "needed when --host is not a loopback address",
    )
    net.add_argument("--open", action="store_true", help="serve a network without a join code, on purpose")
    net.add_argument("--max-sessions", type=int, default=None, metavar="N", help="most tabs at once (default: none)")
    net.add_argument(
        "--max-per-address",
        type=int,
        default=None,
        metavar="N",
        help="most tabs at once from one address (default: no limit on loopback, 10 on a network; 0: no limit)",
    )
    net.add_argument(
        "--idle-minutes",
        type=float,
        default=None,
        metavar="M",
        help="pause a tab with no input for M minutes, free it 5 minutes later (default: off on loopback, "
        "30 on a network; 0: off)",
    )
    net.add_argument("--certfile", default=None, metavar="PEM", help="serve HTTPS with this certificate (chain)")
    net.add_argument("--keyfile", default=None, metavar="PEM", help="... and this private key")
    s.set_defaults(func=cmd_serve)

    ls = sub.add_parser("lessons", help="list or check guided lessons (the shipped ones, or those in DIR)")
    ls.add_argument("action", choices=["list", "check"])
    ls.add_argument("dir", nargs="?", default=None, metavar="DIR", help="a directory of lesson files (*.toml)")
    ls.add_argument(
        "--run",
        action="store_true",
        help="check: also run every step headless and compare its check with the lesson's answer",
    )
    ls.set_defaults(func=cmd_lessons)

    r = sub.add_parser(
        "run",
        help="simulate one controller on one reference; print metrics, write CSV",
        epilog=set_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("--controller", default=MPCFast.name, help="one of " + ", ".join(CONTROLLERS))
    r.add_argument("--reference", default="septic", help="one of " + ", ".join(REFERENCES))
    r.add_argument(
        "--disturbance",
        default=None,
        help="impact: the pendulum strikes the link (Fig. 9); push: a known torque tau_push from t_push; "
        "wall: a wall at q_wall (Sec. IV-C; their values with --set)",
    )
    r.add_argument("--duration", type=float, default=None, help="simulated time [s] (default: the reference's)")
    r.add_argument("--set", nargs="+", action="extend", default=[], metavar="NAME=VALUE", help=SET_HELP)
    r.add_argument("--realism", default="ideal", help=REALISM_HELP)
    r.add_argument("--out", default=None, metavar="FILE.csv", help="write the trajectory as CSV")
    _robot_flags(r)
    r.set_defaults(func=cmd_run)

    c = sub.add_parser(
        "compare",
        help="every controller on one reference, beside the paper's Table II",
        epilog=set_list("a gain also as CONTROLLER.GAIN=VALUE: that compared controller's own, e.g. sp.gamma_rf=3"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("--reference", default="chirp", help="one of " + ", ".join(REFERENCES))
    c.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    c.add_argument("--set", nargs="+", action="extend", default=[], metavar="NAME=VALUE", help=SET_HELP)
    c.add_argument("--realism", default="ideal", help=REALISM_HELP)
    c.add_argument("--out", default=None, metavar="DIR", help="write one CSV per controller")
    c.add_argument(
        "--controllers",
        default=None,
        metavar="NAME,NAME,...",
        help="compare 2 to 5 of " + ", ".join(CONTROLLERS) + " in lockstep (default: all, one by one); "
        "--set NAME.GAIN=VALUE gives one of them its own gain, e.g. sp.gamma_rf=2",
    )
    c.add_argument(
        "--disturbance", default=None, help="impact, push or wall (as for run), the same for every run's link"
    )
    c.add_argument(
        "--repeat",
        action="store_true",
        help="the reference as the lab runs it: started at t = 0 and repeated past its duration (step and "
        "septic out and back, the chirp up and back down), every run in lockstep; what the lab's report reruns",
    )
    c.add_argument(
        "--report",
        default=None,
        metavar="FILE.html",
        help="write a self-contained HTML lab report: setup, table, plots, the command that reruns it",
    )
    _robot_flags(c)
    c.set_defaults(func=cmd_compare)

    rp = sub.add_parser("reproduce", help="the paper's results as PNG + CSV files")
    rp.add_argument(
        "which",
        choices=[
            "table2",
            "fig4",
            "fig5",
            "fig6",
            "fig7",
            "fig8",
            "fig9",
            "all",
            "arm",
            "claims",
            "interaction",
            "gap",
        ],
        help="a table or figure of the paper, all of them, arm: the arm-3 table and the QP time against n and "
        "N_C, claims: the Sec. IV claims table, interaction: the stiffness the link shows and the wall of "
        "Sec. IV-C, or gap: the chirp errors of each candidate cause of the hardware gap (arm, claims, "
        "interaction and gap are not part of all; claims runs every realism preset)",
    )
    rp.add_argument(
        "--fit",
        action="store_true",
        help="gap: also fit the fitted preset to Table II again (~10 min) and write fitted.json into --out",
    )
    rp.add_argument(
        "--readme",
        metavar="FILE",
        help="claims: also write the tables into FILE between its claims markers (the README's)",
    )
    rp.add_argument("--out", default="out", metavar="DIR", help="output directory (default ./out)")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.add_argument(
        "--realism", default="ideal", help=REALISM_HELP + "; other than ideal, into the subfolder DIR/<preset>/"
    )
    rp.set_defaults(func=cmd_reproduce)

    b = sub.add_parser("bench", help="measure loop speed and QP solve times on this machine")
    b.add_argument("--repeats", type=int, default=3, help="runs of the 20 s MPC-fast chirp (best is reported)")
    b.add_argument(
        "--sessions",
        type=_session_counts,
        default=None,
        metavar="N,N,...",
        help="also run N lab sessions at once and report each one's real-time factor",
    )
    b.add_argument("--session-seconds", type=float, default=10.0, help="wall time per session benchmark [s]")
    b.add_argument(
        "--compare", action="store_true", help="with --sessions: each session compares all five controllers in lockstep"
    )
    b.add_argument(
        "--class",
        dest="klass",
        type=int,
        default=None,
        metavar="N",
        help="only the class benchmark: N tabs stay open while 50 are opened and closed in a loop; then 200 "
        "tabs opened and closed one after another, and a bystander's change during one tab's flood",
    )
    b.add_argument("--class-seconds", type=float, default=300.0, help="wall time of the class benchmark [s]")
    b.add_argument(
        "--batch",
        type=int,
        default=None,
        metavar="RUNS",
        help="only the batch benchmark: RUNS 20 s MPC-fast chirps, single loop against one batch on one "
        "core, and the sweep on 1 and 2 local Dask workers",
    )
    b.add_argument(
        "--fairness",
        default=None,
        metavar="CASES",
        help="only the bystander benchmark: a tab's frame gaps, Reset delay and pace while other tabs "
        "run slow setups or flood the server (all, or a comma-separated list of osqp3, mpc-full2, "
        "lessons3, maps100, sweeps4, flood-KIND); --session-seconds per case",
    )
    b.add_argument(
        "--robot",
        default=None,
        metavar="ROBOT",
        help="arm-1, arm-2 or arm-3: the arm's benchmark (its MPC-fast loop, each MPC's QP time, the batched "
        "plant); with --sessions, lab sessions of that arm",
    )
    b.add_argument(
        "--flood",
        default=None,
        metavar="CASES",
        help="only the flood benchmark: a bystander tab's frame gaps, pace and Reset delay while one tab "
        "sends 10,000 K values (flood) or 100 tabs open and close (churn), beside the bystander alone "
        "(none); all, or a comma-separated list of none, flood, churn",
    )
    b.set_defaults(func=cmd_bench)

    sw = sub.add_parser("sweep", help="a parameter study from a TOML spec, in batches on Dask; results as parquet")
    sw.add_argument("spec", metavar="SPEC", help="the study: a TOML file (see fjmpc_lab/runs/sweep.py or the README)")
    sw.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="results directory; the same DIR again computes only the missing runs",
    )
    sw.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="a running dask.distributed scheduler (default: a local cluster, one worker per core)",
    )
    sw.add_argument("--workers", type=int, default=None, help="local worker processes (0: in this process)")
    sw.add_argument(
        "--chunk",
        type=int,
        default=256,
        help="runs per chunk, each one batch (default 256: a batch gains on the loop up to ~1000 runs)",
    )
    sw.add_argument("--csv", action="store_true", help="also write DIR/results.csv")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except FjmpcLabError as e:
        print(f"fjmpc-lab: error: {e}", file=sys.stderr)
        return int(getattr(e, "exit_code", 2))  # 2: bad input; a sweep that could not go on says 1
    except OSError as e:  # e.g. the disk filled up while writing the output
        print(f"fjmpc-lab: error: cannot write {e.filename or 'the output'}: {e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
