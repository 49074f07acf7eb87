"""``fjmpc-lab run/compare --robot arm-N``: the arm's side of the command line (``cli.py`` routes here).

The single joint's path is not touched: ``--robot joint`` (the default) never comes here.
``--disturbance impact`` is the pendulum strike on the last link (``engine.arm_strike``, its
fields by ``--set m_p=…``, ``strike_point=…``). What the arm does not have yet is refused in one
line naming the flag (a push or the wall, a realism other than ideal, compare's --repeat and --report).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from fjmpc_lab.errors import ParameterError


def _settings(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ParameterError("--set", "NAME=VALUE", item)
        out[name.strip()] = text.strip()
    return out


def _refuse_unsupported(a: argparse.Namespace, flags: tuple[str, ...]) -> None:
    words = {
        "realism": ("--realism", "ideal on the arm (its sensors are exact, its plant the model)"),
        "repeat": ("--repeat", "off on the arm (the lab's live reference is the joint's only, for now)"),
        "report": ("--report", "not given on the arm (the HTML report is the joint's only, for now)"),
    }
    for flag in flags:
        value = getattr(a, flag, None)
        if flag == "realism" and value in (None, "ideal"):
            continue
        if value:
            name, allowed = words[flag]
            raise ParameterError(name, allowed, value)


def _setup(a: argparse.Namespace, controller: str) -> Any:
    from fjmpc_lab.runs.arm_setup import arm_setup

    return arm_setup(a.robot, controller, a.reference, duration=a.duration, urdf=a.urdf, settings=_settings(a.set))


def _metric(v: float, unit: str) -> str:
    return "–" if math.isnan(v) else f"{v:.4g} {unit}".rstrip()


def _table(runs: dict[str, Any], n: int) -> str:
    """Per controller, per joint: RMS error [rad] and peak |τ_m| [N·m]; the QP time median and p99 [µs]."""
    head = f"  {'controller':<10}" + "".join(f" {'rmse q_' + str(i + 1):>10}" for i in range(n))
    head += "".join(f" {'peak τ_m,' + str(i + 1):>11}" for i in range(n)) + f" {'QP med µs':>10} {'QP p99 µs':>10}"
    lines = [head]
    for name, tr in runs.items():
        m = tr.metrics
        row = f"  {name:<10}" + "".join(f" {m[f'rmse_q_{i + 1}']:>10.3g}" for i in range(n))
        row += "".join(f" {m[f'peak_tau_m_{i + 1}']:>11.4g}" for i in range(n))
        for k in ("qp_solve_median_s", "qp_solve_p99_s"):
            row += f" {'–':>10}" if math.isnan(m[k]) else f" {m[k] * 1e6:>10.1f}"
        lines.append(row)
    return "\n".join(lines)


def run_arm(a: argparse.Namespace, check_out: Any) -> int:
    """``fjmpc-lab run --robot arm-N``: one controller on the arm, per-joint metrics, the CSV."""
    from fjmpc_lab.engine.arm_strike import ArmStrike
    from fjmpc_lab.runs.arm_run import ArmRunner

    _refuse_unsupported(a, ("realism",))
    setup = _setup(a, a.controller)
    strike = setup.make_disturbance(a.disturbance)
    out = check_out(a.out)
    runner = ArmRunner(setup.params, setup.controller, setup.make_gains(), disturbance=strike)  # the URDF is read here
    runner.reference = setup.make_reference(runner.arm)
    runner.reset()
    steps = _steps(setup, runner)
    runner.step(steps)
    tr = runner.trajectory()
    print(
        f"{setup.controller} on {setup.reference} ({setup.robot}, {setup.n} joints): {len(tr)} steps, "
        f"{len(tr) * runner.Ts:g} s simulated"
    )
    m = tr.metrics
    amps = ", ".join(f"{v:.3g}" for v in _amplitudes(runner.reference))
    print(f"  amplitudes [rad]     {amps}")
    for i in range(setup.n):
        j = i + 1
        print(
            f"  joint {j}: rmse_q {_metric(m[f'rmse_q_{j}'], 'rad')}, peak |τ_m| {_metric(m[f'peak_tau_m_{j}'], 'N·m')}"
            f" of ±{setup.params.tau_max[i]:g}"
        )
    for k in ("qp_solve_median_s", "qp_solve_p99_s"):
        print(f"  {k:<20} {'– (no QP)' if math.isnan(m[k]) else _metric(m[k], 's')}")
    if isinstance(strike, ArmStrike):
        print("  " + _strike_line(runner.strike))
    elif strike is not None:
        print("  " + _push_line(runner.strike, tr))
    if out:
        tr.to_csv(out)
        print(f"wrote {out}")
    return 0


def compare_arm(a: argparse.Namespace, check_out: Any) -> int:
    """``fjmpc-lab compare --robot arm-N``: the arm's controllers one after the other on one reference."""
    from fjmpc_lab.engine.arm_control.registry import ARM_CONTROLLERS
    from fjmpc_lab.engine.arm_strike import ArmStrike
    from fjmpc_lab.runs.arm_run import ArmRunner

    _refuse_unsupported(a, ("realism", "repeat", "report"))
    if a.controllers is None:
        names = tuple(ARM_CONTROLLERS)
    else:
        names = tuple(dict.fromkeys(n.strip() for n in a.controllers.split(",")))
        for n in names:
            if n not in ARM_CONTROLLERS:
                raise ParameterError("--controllers", "names among " + ", ".join(ARM_CONTROLLERS) + " (the arm's)", n)
    setups = {n: _setup(a, n) for n in names}  # every one checked before anything runs
    strike = next(iter(setups.values())).make_disturbance(a.disturbance)
    out = check_out(a.out, is_dir=True)
    runs = {}
    first = next(iter(setups.values()))
    for name, setup in setups.items():
        runner = ArmRunner(setup.params, name, setup.make_gains(), disturbance=strike)
        runner.reference = setup.make_reference(runner.arm)
        runner.reset()
        runner.step(_steps(setup, runner))
        runs[name] = runner.trajectory()
    print(f"The arm's controllers on the {first.reference} reference ({first.robot}, {first.n} joints; simulation)")
    if strike is not None:
        same = "pendulum" if isinstance(strike, ArmStrike) else "push"
        print(f"  with a {strike.describe()} (the same {same} for every controller)")
    print()
    print(_table(runs, first.n))
    if out:
        out.mkdir(parents=True, exist_ok=True)
        for name, tr in runs.items():
            tr.to_csv(out / f"{first.robot}_{first.reference}_{name}.csv")
        print(f"\nwrote {len(runs)} CSV files to {out}")
    return 0


def _push_line(s: Any, tr: Any) -> str:
    """What the push did: its force and point, the joints' share, and how far the joints yield at the end."""
    if s is None or not s.received.any():
        return "push: it did not begin within the run"
    h = ", ".join(f"{v:.3g}" for v in s.received)
    last = tr.joint("tau_ext")[-1]
    dq = ", ".join(f"{v:.3g}" for v in tr.joint("q")[-1] - tr.joint("q_d")[-1])
    return (
        f"push of {s.F:.4g} N at {s.r:g} m on the last link: ∫τ_ext dt = ({h}) N·m·s; at the end "
        f"τ_ext = ({', '.join(f'{v:.3g}' for v in last)}) N·m and q − q_d = ({dq}) rad"
    )


def _strike_line(s: Any) -> str:
    """What the strike did: its impulse along n, the arm's effective mass there, the joints' share."""
    if s is None or s.P is None:
        return "strike: the pendulum did not reach the link within the run"
    q = ", ".join(f"{v:.3g}" for v in s.q_strike)
    h = ", ".join(f"{v:.3g}" for v in s.received)
    body = " (the pendulum a body: P its ∫F dt)" if s.strike.form == "collision" else ""
    return (
        f"strike at {s.r:g} m on the last link{body}: P = {s.P:.4g} N·s along n, m_eff = {s.m_eff:.4g} kg "
        f"at q* = ({q}) rad; ∫τ_ext dt = ({h}) N·m·s"
    )


def _steps(setup: Any, runner: Any) -> int:
    from fjmpc_lab.runs.arm_run import MAX_STEPS

    T = runner.reference.duration if setup.duration is None else setup.duration
    steps = int(round(T / runner.Ts))
    if steps > MAX_STEPS:
        raise ParameterError("duration", f"at most {MAX_STEPS * runner.Ts:g} s", T)
    return steps


def _amplitudes(ref: Any) -> tuple[float, ...]:
    from fjmpc_lab.engine.arm_reference import amplitudes

    return amplitudes(ref)


__all__ = ["compare_arm", "run_arm"]
