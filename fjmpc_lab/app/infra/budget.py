"""Each tick's stepping time, shared fairly among the sessions: a slow setup falls behind alone.

The scheduler gives the sessions' steps at most ``SIM_SHARE`` of the wall time together
(of each tick's period, or of the time since the last tick when ticks come late: the rest
is for building and sending frames, and for the event loop's reads). A session asks
for its due steps times its cost per step (measured as it steps, per controller); the
budget is split max-min fairly (``fair_shares``): a session that asks for less than an
equal share gets all it asks for, and what it leaves goes to the others. A session whose
due steps cost more than its share takes fewer steps and falls behind real time, while
every other session keeps its pace. A share smaller than one step is kept as credit until
it pays for one (deficit round robin), so even a setup whose single step costs more than a
tick makes progress, at most one step per pay-out. Sessions running flat out (and lesson
runs) ask for all the budget they can get and share what the real-time sessions leave.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

SIM_SHARE = 0.5  #: fraction of each tick the sessions' steps may take together
EWMA = 0.3  #: weight of the newest measurement in a session's cost per step
RISE = 3.0  #: a measurement counts as at most this many times the estimate it updates
PROBE = 1  #: steps a session takes while its cost is unknown (new or changed controller) [steps]


def fair_shares(demands: Sequence[float], budget: float) -> list[float]:
    """Max-min fair split of ``budget``: each gets min(demand, level), with the level at which
    the shares add up to the budget (or every demand met). Demands may be ``math.inf``."""
    shares = [0.0] * len(demands)
    left, k = budget, len(demands)
    for i in sorted(range(len(demands)), key=demands.__getitem__):
        shares[i] = min(demands[i], left / k)
        left -= shares[i]
        k -= 1
    return shares


@dataclass
class _Account:
    of: Hashable  #: what the cost was measured for (the controller: a new one is measured again)
    cost: float | None = None  #: wall time per step [s]
    credit: float = 0.0  #: share not yet spent, kept while the session is behind [s]
    share: float = 0.0  #: this tick's share [s]
    capped: bool = False  #: this tick's plan gave it fewer steps than it asked for


class StepBudget:
    """The accounts of the sessions (by key): their cost per step, credit and this tick's share.

    Attributes:
        capped: keys of the sessions the last plan held below their due steps.
    """

    def __init__(self) -> None:
        self._accounts: dict[Hashable, _Account] = {}
        self.capped: set[Hashable] = set()

    def plan(self, asks: Sequence[tuple[Hashable, Hashable, int, bool]], budget: float) -> list[int]:
        """Steps each session may take this tick. ``asks``: (session key, what its cost belongs
        to (e.g. its controller), due steps, flat out: wants all it can get) per session."""
        accounts = []
        for key, of, _, _ in asks:
            a = self._accounts.get(key)
            if a is None or a.of != of:
                a = self._accounts[key] = _Account(of)
            accounts.append(a)
        demands = [
            math.inf if flat else (0.0 if a.cost is None else due * a.cost)
            for a, (_, _, due, flat) in zip(accounts, asks, strict=True)
        ]
        shares = fair_shares(demands, budget)
        steps, self.capped = [], set()
        for a, share, (key, _, due, flat) in zip(accounts, shares, asks, strict=True):
            a.share = share
            if share == math.inf:  # no budget (tests, benchmarks of the steps alone)
                n = due
            elif a.cost is None:
                n = min(due, PROBE)
            else:
                n = min(due, int((share + max(a.credit, 0.0)) / a.cost)) if a.cost > 0 else due
            a.capped = n < due
            if a.capped and not flat:
                self.capped.add(key)
            steps.append(n)
        return steps

    def spent(self, key: Hashable, steps: int, seconds: float) -> None:
        """``key`` took ``steps`` steps in ``seconds`` [s] of this tick."""
        a = self._accounts.get(key)
        if a is None:
            return
        if steps > 0:
            c = seconds / steps
            if a.cost is not None:  # one slow slice (a collection, the machine busy) raises it at most
                c = (1.0 - EWMA) * a.cost + EWMA * min(c, RISE * a.cost)  # RISE-fold: else a cheap session
            a.cost = c  # held back by one outlier would wait long for the steps that measure it again
        if a.capped and a.cost is not None:  # behind: what it could not spend waits for the next ticks
            a.credit = min(a.credit + a.share - seconds, max(a.cost, a.share))
            a.credit = max(a.credit, -a.cost)
        else:
            a.credit = 0.0

    def forget(self, keep: set[Hashable]) -> None:
        """Drop the accounts of sessions not in ``keep`` (closed tabs)."""
        for key in [k for k in self._accounts if k not in keep]:
            del self._accounts[key]

    def cost(self, key: Hashable) -> float | None:
        """The measured wall time per step of ``key`` [s], or None."""
        a = self._accounts.get(key)
        return None if a is None else a.cost
