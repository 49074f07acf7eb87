"""Does a controller run alike on every path? ``check_controller(name)`` says, path by path.

A controller is one module: its ``compute``, and, for batches and the lab's scheduler, its
``array_law`` (``fjmpc_lab.engine.controllers.arrays``). Every path that steps it must give
the run ``simulate`` gives:

* ``batch``: ``simulate_batch``, the setups as one batch (its array law, or run by run);
* ``lockstep``: each setup in a ``Lockstep`` beside another registered controller, advanced
  in uneven chunks;
* ``lab``: ``RunnerBatch``, the lab scheduler's batched path: live runners of one structure
  advanced together in uneven chunks (0 included). The measured loop is not batched there,
  so the measured setup is left out of this path. (The sessions' own side, ``LabSession``s
  stepped by the scheduler's ``_step_batch``, sits in the layers above; the tests run it.)

The setups, 0.5 s each: the paper's joint on a septic; a tight torque limit (a QP's bounds
active) with other gains on a chirp; gravity (RK4) with a model error and Coulomb friction
on a step; the measured loop (encoders, noise, offset, filtered τ̇, a step's delay). Every
logged column but the QP's wall time (``qp_solve_s``) must equal ``simulate``'s to ``tol``,
absolute and relative (``numpy.isclose``), with the same length and the same safety stop.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from fjmpc_lab.engine.controllers.registry import CONTROLLERS, PRESETS, make_controller, stepped_alone
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import Chirp, Reference, Septic, Step
from fjmpc_lab.engine.safety import SafetyStop
from fjmpc_lab.engine.schema import LOG_COLUMNS
from fjmpc_lab.errors import FjmpcLabError
from fjmpc_lab.runs.batch import simulate_batch
from fjmpc_lab.runs.lockstep import Lockstep
from fjmpc_lab.runs.runner_batch import RunnerBatch, batchable
from fjmpc_lab.runs.simulate import Runner, simulate
from fjmpc_lab.runs.trajectory import CSV_COLUMNS, Trajectory

TOL = 1e-9  #: absolute and relative tolerance of every comparison
DURATION = 0.5  #: length of each setup's run [s]
PATHS = ("batch", "lockstep", "lab")
#: the compared columns: all but the QP's wall time (a batch's time is shared among its runs)
COMPARED = tuple(c for c in CSV_COLUMNS if c != "qp_solve_s")
_LOG_COMPARED = [i for i, c in enumerate(LOG_COLUMNS) if c != "qp_solve_s"]

#: the measured loop's realism: a model error, friction and every sensor effect at once
MEASURED = Realism(
    K=320.0,
    coulomb=1.0,
    d_theta=0.3,
    encoder_bits=18,
    tau_noise=0.05,
    tau_offset=0.1,
    dtau="filtered",
    dtau_cutoff=80.0,
    delay=1,
    seed=7,
)


@dataclass(frozen=True)
class Setup:
    """One run of the check: the model joint, the gains, the reference and the realism."""

    label: str
    joint: JointParams
    gains: Gains
    reference: Reference
    realism: Realism


def setups(name: str) -> list[Setup]:
    """The check's setups for controller ``name`` (its preset; another ω_n in the second)."""
    g = PRESETS[name]
    return [
        Setup("paper joint, septic", JointParams(), g, Septic(0.4, T=0.3, t0=0.1), Realism()),
        Setup(
            "tau_max 25, omega_n 22, chirp",
            JointParams(tau_max=25.0),
            dataclasses.replace(g, omega_n=22.0),
            Chirp(0.15, T=1.0),
            Realism(),
        ),
        Setup("gravity, model error, step", JointParams(mgl=5.0), g, Step(0.3), Realism(K=320.0, coulomb=1.0)),
        Setup("measured loop, chirp", JointParams(), g, Chirp(0.1, T=1.0), MEASURED),
    ]


class ConformanceError(FjmpcLabError, AssertionError):
    """A controller's paths disagree; the message is the ``Conformance`` report."""


@dataclass
class Conformance:
    """What ``check_controller`` found.

    Attributes:
        controller: the controller's name.
        vectorised: batches step it with its array law (False: run by run through ``compute``).
        worst: each path → the largest |difference| from ``simulate`` over its columns and setups.
        failures: one line per disagreement (path, setup, column, step, the two values).
    """

    controller: str
    vectorised: bool
    worst: dict[str, float] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every path equals ``simulate`` to the tolerance."""
        return not self.failures

    def __str__(self) -> str:
        how = "its array law" if self.vectorised else "run by run (no array law, or state between steps)"
        head = f"{self.controller}: batches step it by {how}; " + ", ".join(
            f"{p} max |Δ| {d:.3g}" for p, d in self.worst.items()
        )
        if self.ok:
            return f"{head}: every path equals simulate to {TOL:g}"
        return "\n".join([f"{head}: {len(self.failures)} disagreement(s) (tolerance {TOL:g})", *self.failures])

    def check(self) -> Conformance:
        """This report if every path agrees, else ConformanceError with it."""
        if not self.ok:
            raise ConformanceError(str(self))
        return self


def _differ(a: np.ndarray, b: np.ndarray, tol: float) -> Iterator[int]:
    """The rows where a and b (one column each) differ by more than ``tol``, NaN equal to NaN."""
    yield from np.flatnonzero(~np.isclose(a, b, rtol=tol, atol=tol, equal_nan=True)).tolist()


class _Compare:
    def __init__(self, report: Conformance, tol: float) -> None:
        self.report, self.tol = report, tol

    def stops(self, path: str, label: str, got: SafetyStop | None, want: SafetyStop | None) -> None:
        if got != want:
            self.report.failures.append(f"{path} [{label}]: safety stop {got} where simulate has {want}")

    def columns(self, path: str, label: str, names: tuple[str, ...], got: np.ndarray, want: np.ndarray) -> None:
        """Compare ``got`` with ``want``, (steps, columns) each, column by column."""
        if got.shape != want.shape:
            self.report.failures.append(f"{path} [{label}]: {got.shape[0]} steps where simulate has {want.shape[0]}")
            return
        diff = np.abs(got - want)
        worst = float(np.max(np.where(np.isnan(diff), 0.0, diff), initial=0.0))
        self.report.worst[path] = max(self.report.worst.get(path, 0.0), worst)
        for j, c in enumerate(names):
            rows = list(_differ(got[:, j], want[:, j], self.tol))
            if rows:
                k = rows[0]
                self.report.failures.append(
                    f"{path} [{label}]: {c} differs at {len(rows)} step(s), first at step {k}: "
                    f"{got[k, j]!r} against simulate's {want[k, j]!r}"
                )


def _columns(tr: Trajectory) -> np.ndarray:
    return np.column_stack([tr.columns[c] for c in COMPARED])


def check_controller(name: str, *, tol: float = TOL, duration: float = DURATION) -> Conformance:
    """Run the registered controller ``name`` on every path and compare each with ``simulate``.

    Returns the report (``Conformance.check()`` raises ``ConformanceError`` with it if a path
    disagrees); the caller decides. See the module doc for the paths and setups.
    """
    report = Conformance(name, not stepped_alone(name))  # (refuses an unknown name)
    runs = setups(name)
    cmp = _Compare(report, tol)
    steps = round(duration / runs[0].joint.Ts)
    alone = [
        simulate(name, s.reference, joint=s.joint, gains=s.gains, realism=s.realism, duration=duration) for s in runs
    ]
    batch = simulate_batch(
        name,
        [s.reference for s in runs],
        joints=[s.joint for s in runs],
        gains=[s.gains for s in runs],
        realisms=[s.realism for s in runs],
        duration=duration,
        keep_logs=True,
    )
    assert batch.trajectories is not None
    for s, got, want in zip(runs, batch.trajectories, alone, strict=True):
        cmp.stops("batch", s.label, got.stop, want.stop)
        cmp.columns("batch", s.label, COMPARED, _columns(got), _columns(want))
    other = next(n for n in CONTROLLERS if n != name)
    chunks = np.random.default_rng(5).integers(0, 60, 200)
    for s, want in zip(runs, alone, strict=True):
        ls = Lockstep((name, other), gains={name: s.gains}, joint=s.joint, reference=s.reference, realism=s.realism)
        for n in chunks:
            left = steps - round(ls.t / s.joint.Ts)
            if left <= 0:
                break
            ls.advance(int(min(n, left)))
        got = ls.trajectory(name)
        cmp.stops("lockstep", s.label, got.stop, want.stop)
        cmp.columns("lockstep", s.label, COMPARED, _columns(got), _columns(want))
    _lab(cmp, name, [s for s in runs if s.realism.sensors_ideal], steps, chunks)
    return report


def _lab(cmp: _Compare, name: str, runs: list[Setup], steps: int, chunks: np.ndarray) -> None:
    """The lab's batched path: the runners together in uneven chunks against each advanced alone
    (``simulate``'s loop, chunk by chunk)."""

    def runners() -> list[Runner]:
        return [Runner(make_controller(name, s.joint, s.gains), s.reference, realism=s.realism) for s in runs]

    together, alone = runners(), runners()
    keys = {batchable(r) for r in together}
    if len(keys) != 1 or None in keys:
        cmp.report.failures.append(f"lab: the ideal setups are not one batch (keys {keys})")
        return
    batch = RunnerBatch()
    logs: list[list[np.ndarray]] = [[] for _ in runs]
    want: list[list[np.ndarray]] = [[] for _ in runs]
    rng = np.random.default_rng(7)
    for n in chunks:
        if min(r.k for r in alone) >= steps:
            break
        draws = rng.integers(0, int(n) + 1, len(runs))
        each = [int(min(v, max(steps - r.k, 0))) for v, r in zip(draws, alone, strict=True)]
        blocks = batch.advance(together, each)
        for i, (r, k) in enumerate(zip(alone, each, strict=True)):
            a, b = blocks[i], r.advance(k)
            logs[i].append(a.log[:, _LOG_COMPARED])
            want[i].append(b.log[:, _LOG_COMPARED])
            cmp.stops("lab", runs[i].label, a.stop, b.stop)
    names = tuple(LOG_COLUMNS[i] for i in _LOG_COMPARED)
    for i, s in enumerate(runs):
        cmp.columns("lab", s.label, names, np.concatenate(logs[i]), np.concatenate(want[i]))
        state = np.array(together[i].x) - np.array(alone[i].x)
        if together[i].k != alone[i].k or not np.allclose(state, 0.0, atol=cmp.tol):
            cmp.report.failures.append(f"lab [{s.label}]: runner ends at step {together[i].k} in state {together[i].x}")


__all__ = ["COMPARED", "PATHS", "TOL", "Conformance", "ConformanceError", "Setup", "check_controller", "setups"]
