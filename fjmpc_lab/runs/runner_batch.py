"""Many live ``Runner``s of one controller structure advanced together, as arrays.

The lab steps every session a chunk of ≈17 steps per tick; run one after another, 100
MPC-fast sessions spend about 0.6 of a core in Python's per-step overhead. ``RunnerBatch``
advances the runners that share a controller structure (``batch.structure``: period,
preview, QP shape) in one loop over the chunk, each step for all of them at once, with
the batch runner's laws, plants and step (``batch.law_for``, ``PlantBatch``,
``kernel.Kernel``). Each runner ends in the state, and each returned ``Block`` holds the
log, that its own ``Runner.advance`` gives, to rounding (the tests hold it to 1e-9), except
the QP solve time, which is the batch's time shared among its runs. Each runner may take
its own number of steps.

Only the flat loop is batched (``batchable``): exact sensors and no collision; the
measured loop (noise, encoders, delay) stays with ``Runner.advance``.
"""

from __future__ import annotations

import gc
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np

from fjmpc_lab.engine.plant import PlantBatch
from fjmpc_lab.engine.safety import SafetyStop
from fjmpc_lab.engine.schema import LOG_COLUMNS, Block
from fjmpc_lab.runs.batch import law_for, structure
from fjmpc_lab.runs.kernel import Kernel, ideal_measurement, log_rows
from fjmpc_lab.runs.simulate import Runner

CACHED = 16  #: laws and plants kept, by the identity of their runners' controllers and plants (no hashing per tick)


def batchable(runner: Runner) -> Hashable | None:
    """The key of the runners ``runner`` may be advanced with, or None if it must go alone."""
    re = runner.realism
    d = runner.disturbance
    if not re.sensors_ideal or (d is not None and d.in_loop(re)) or re.single_only:
        return None  # the measured chain, the collision, the sticking gear's and the load's state go alone
    return (type(runner.controller), structure(runner.controller))


class RunnerBatch:
    """Advances runners of one ``batchable`` key together; keeps their laws and plants between calls."""

    def __init__(self) -> None:
        self._laws: dict[tuple[int, ...], tuple[list[Any], Any]] = {}
        self._plants: dict[tuple[int, ...], tuple[list[Any], PlantBatch]] = {}

    def _law(self, runners: Sequence[Runner]) -> Any:
        ctrls = [r.controller for r in runners]
        key = tuple(map(id, ctrls))
        hit = self._laws.get(key)
        if hit is None:  # (the controllers are kept with the law: their ids stay theirs)
            if len(self._laws) >= CACHED:
                self._laws.pop(next(iter(self._laws)))
            hit = self._laws[key] = (ctrls, law_for(ctrls))  # each runner brings its own reference rows
        return hit[1]

    def _plant(self, runners: Sequence[Runner]) -> PlantBatch:
        plants = [r.plant for r in runners]  # a runner's plant is replaced whenever its joint or realism changes
        key = tuple(map(id, plants))
        hit = self._plants.get(key)
        if hit is None:  # (the plants are kept with the batch: their ids stay theirs)
            if len(self._plants) >= CACHED:
                self._plants.pop(next(iter(self._plants)))
            hit = self._plants[key] = (plants, PlantBatch([p.params for p in plants], [p.coulomb for p in plants]))
        return hit[1]

    def advance(self, runners: Sequence[Runner], steps: Sequence[int]) -> list[Block]:
        """Advance ``runners[i]`` by ``steps[i]`` steps (fewer if its safety stop trips); their logs.

        Every runner must have the same ``batchable`` key. The garbage collector is held off
        meanwhile, as in ``Runner.advance``.
        """
        collect = gc.isenabled()
        gc.disable()
        try:
            return self._advance(runners, steps)
        finally:
            if collect:
                gc.enable()

    def _advance(self, runners: Sequence[Runner], steps: Sequence[int]) -> list[Block]:
        m = len(runners)
        law, plant = self._law(runners), self._plant(runners)
        r0 = runners[0]
        Ts, P = r0.plant.params.Ts, r0.controller.preview
        want = np.array([n if r.stop is None else 0 for r, n in zip(runners, steps, strict=True)])
        N = int(want.max(initial=0))
        t = [(r.k + np.arange(N + P + 1)) * Ts for r in runners]
        R = np.stack([r.reference.evaluate(ti) for r, ti in zip(runners, t, strict=True)])  # (m, N + P + 1, 3)
        ext = np.zeros((N, m))
        for i, r in enumerate(runners):
            if r.disturbance is not None:
                ext[:, i] = r.disturbance.torque(t[i][:N], Ts, r.plant.params.M)
        K, tau_max = plant.K, np.array([r.plant.params.tau_max for r in runners])
        safe = [r.safety for r in runners]
        K_true = [r.plant.params.K for r in runners]
        boxes = [s.box(k, r.plant.params.tau_max) for s, k, r in zip(safe, K_true, runners, strict=True)]
        dq_ok = np.array([b[0] for b in boxes])
        defl_ok = np.array([b[1] for b in boxes])
        kernel = Kernel(law, plant, tau_max, dq_ok, defl_ok)
        x = np.array([r.x for r in runners], dtype=float).T  # (4, m)
        logs = np.zeros((N, m, len(LOG_COLUMNS)))
        done = np.zeros(m, dtype=int)
        stops: list[SafetyStop | None] = [r.stop for r in runners]
        applied = np.array([r._applied for r in runners])
        with np.errstate(all="ignore"):
            for j in range(N):
                active = want > j
                if not active.any():
                    break
                y = ideal_measurement(x, K)
                law_out, tm, xn, out = kernel.step(x, y, R[:, j : j + P + 1], j, active, ext[j])
                logs[j] = log_rows(x, law_out, tm)
                applied = np.where(active, tm, applied)
                x = np.where(active, xn, x)
                done += active
                nq, ndq, nth = x[0], x[1], x[2]
                out &= active
                for o in np.flatnonzero(out).tolist():  # outside the box: the envelope's own check, with its message
                    why = safe[o].violation(float(nq[o]), float(ndq[o]), float(nth[o]), K_true[o], float(tau_max[o]))
                    if why is not None:
                        stops[o] = SafetyStop((runners[o].k + j + 1) * Ts, why)
                        want[o] = j + 1
        blocks = []
        for i, r in enumerate(runners):
            n = int(done[i])
            r.x = tuple(float(v) for v in x[:, i])
            r.k += n
            r.stop = stops[i]
            r._applied = float(applied[i])
            blocks.append(Block(t[i][:n], R[i, :n], ext[:n, i], logs[:n, i].copy(), stops[i]))
        return blocks


__all__ = ["RunnerBatch", "batchable"]
