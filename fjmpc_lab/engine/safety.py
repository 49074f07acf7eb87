"""The safety stop, like the hardware's: the run ends when the joint leaves an envelope."""

from __future__ import annotations

from dataclasses import dataclass

from fjmpc_lab.engine.specs import SPECS, check_number

SAFETY_SPECS = {name: SPECS[name] for name in ("dq_max", "deflection_max")}

#: beyond this any state is a numerical divergence, stopped even with the envelope off
DIVERGED = 1e6


@dataclass(frozen=True)
class SafetyEnvelope:
    """Stop when |q̇| > dq_max [rad/s] or |θ − q| > deflection_max [rad] (if ``enabled``)."""

    dq_max: float = 8.0
    deflection_max: float = 0.5
    enabled: bool = True

    def __post_init__(self) -> None:
        for name, spec in SAFETY_SPECS.items():
            object.__setattr__(self, name, check_number(name, getattr(self, name), spec))

    def violation(self, q: float, dq: float, th: float) -> str | None:
        """Why the state (q, q̇, θ) is outside the envelope, or None if it is inside."""
        if not abs(q) + abs(dq) + abs(th) < DIVERGED:  # also catches NaN
            return "state diverged (non-finite or |x| > 1e6)"
        if not self.enabled:
            return None
        if abs(dq) > self.dq_max:
            v, lim = _beyond(abs(dq), self.dq_max), _exact(self.dq_max)
            return f"link speed |q̇| = {v} rad/s > dq_max = {lim} rad/s"
        if abs(th - q) > self.deflection_max:
            v, lim = _beyond(abs(th - q), self.deflection_max), _exact(self.deflection_max)
            return f"deflection |θ − q| = {v} rad > deflection_max = {lim} rad"
        return None


def _exact(limit: float) -> str:
    """``limit`` in the fewest digits that read back as it (0.5, not 0.500000000000000)."""
    for p in range(1, 18):
        text = f"{limit:.{p}g}"
        if float(text) == limit:
            return text
    return repr(limit)


def _beyond(value: float, limit: float) -> str:
    """``value`` (> ``limit``) in 3 digits, or as many more as it takes to read above the limit:
    a value just past the limit rounded to 3 digits would read "0.5 rad > 0.5 rad"."""
    for p in range(3, 18):
        text = f"{value:.{p}g}"
        if float(text) > limit:
            return text
    return repr(value)


@dataclass(frozen=True)
class SafetyStop:
    """Where a run stopped: time [s] and reason."""

    t: float
    reason: str
