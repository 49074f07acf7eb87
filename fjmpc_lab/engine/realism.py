"""How far the simulated joint is from the controllers' ideal twin: plant, sensors, impact.

A ``Realism`` says three things, each a group of registry parameters (``fjmpc_lab.engine.specs``):

* ``plant.*``: the true plant's parameters where they differ from the model the controllers
  are built on (None: the model's value), and motor-side Coulomb friction;
* ``sensor.*`` and ``seed``: what the controller measures (``fjmpc_lab.engine.sensors``);
* ``impact``: a pendulum impact as the prescribed torque pulse or as a collision of two
  bodies (``fjmpc_lab.engine.contact``).

``Realism()`` is the ideal twin: the plant is the model, every sensor exact, and a run is
bit-for-bit what it was before any of this existed. ``REALISM`` holds the presets by name,
as dicts of registry names; ``make_realism("hardware", {"plant.K": 300.0})`` builds one with
overrides applied after the preset.

The "hardware" preset, fixed from physical arguments about the paper's joint (a DLR LWR III
drive unit, harmonic drive gear, ±100 N·m, with a strain-gauge joint torque sensor; Sec. IV)
before any run with it was looked at:

* ``plant.K = 344`` N·m/rad, 5 % below the model's 362: a stiffness identified from a free
  oscillation (K ∝ ω², the frequency read to ~1 %, the inertias known to ~2 %) is good to a
  few per cent; a harmonic drive in series with the elastic element is softer at the small
  torques of such tests than its rated stiffness, so the error is taken on the soft side.
* ``plant.coulomb = 2`` N·m and ``plant.d_theta = 0.5`` N·m·s/rad at the link: harmonic-drive
  data sheets give no-load starting torques of a few N·cm at the input of size-20/25 units,
  i.e. 2-6 N·m at a 100:1 output, and no-load running torques that grow by about a newton
  metre over the link speeds of the chirp (|q̇_d| up to 3.77 rad/s at 4 Hz); 2 % of the drive's range is the low
  end, a well run-in gear at room temperature. The model keeps d_θ = 0: the paper's
  controllers do not compensate friction.
* ``sensor.tau_noise = 0.05`` N·m (std, at 1 kHz, unfiltered) and ``sensor.tau_offset =
  0.1`` N·m: a strain-gauge joint torque sensor over ±100 N·m resolves about 0.05 % of its
  range per sample (its bridge amplifier's noise, far above a 16-bit converter's 0.003 N·m
  step), and keeps its zero to about 0.1 % of the range between calibrations.
* ``sensor.encoder_bits = 20``: 2^20 counts per link revolution (6.0 µrad), what an absolute
  link-side encoder of such a joint gives, and about what a 14-bit motor encoder gives through
  a 100:1 gear; velocities are then backward differences of the counts, as on the drive.
* ``sensor.dtau = filtered`` with ``sensor.dtau_cutoff = 50`` Hz: the paper's τ̇ is
  "derived numerically, based on τ" (Sec. II); a first-order low-pass at 50 Hz, eight times
  the SP torque loop's 6.3 Hz (phase lag 7° there), takes the differenced noise
  (√2·0.05 N·m/1 ms = 71 N·m/s std) down to 14.5 N·m/s std.
* ``sensor.delay = 1``: one period between sampling and the torque it yields, the
  computation and communication of a 1 kHz joint controller.
* ``seed = 1``: the same noise in every run, so the preset's runs are reproducible.
* ``impact = collision``: a real pendulum is a body; the contact force depends on how the
  controlled link gives way.

The "fitted" preset is not argued: it is the hardware preset with the candidate effects of
``fjmpc_lab.analysis.gap`` (gear stiction and load friction, the torque sensor's bandwidth, a
link mode, the stiffness, q from the motor side) at the values a least-squares fit to the
paper's Table II found within their argued ranges (``fjmpc-lab reproduce gap --fit``; the
values and residuals in ``fitted.json``). It says how near bounded physics comes to the paper.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fjmpc_lab.engine.friction import GearFriction
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.specs import check
from fjmpc_lab.errors import ParameterError

#: the plant's parameters that can differ from the model's (JointParams fields)
PLANT_FIELDS = ("M", "B", "K", "d_q", "d_theta", "mgl")
#: every registry name a Realism holds, in its order
NAMES: tuple[str, ...] = (
    *(f"plant.{f}" for f in PLANT_FIELDS),
    "plant.coulomb",
    "plant.stiction",
    "plant.mu_load",
    "plant.link_mode",
    "plant.link_share",
    "plant.link_zeta",
    "sensor.encoder_bits",
    "sensor.tau_noise",
    "sensor.tau_offset",
    "sensor.dtau",
    "sensor.dtau_cutoff",
    "sensor.tau_cutoff",
    "sensor.q_from",
    "sensor.delay",
    "seed",
    "impact",
)

#: the presets, as values of registry names (the others keep their defaults); see the module doc
REALISM: dict[str, dict[str, Any]] = {
    "ideal": {},
    "hardware": {
        "plant.K": 344.0,
        "plant.coulomb": 2.0,
        "plant.d_theta": 0.5,
        "sensor.tau_noise": 0.05,
        "sensor.tau_offset": 0.1,
        "sensor.encoder_bits": 20,
        "sensor.dtau": "filtered",
        "sensor.dtau_cutoff": 50.0,
        "sensor.delay": 1,
        "seed": 1,
        "impact": "collision",
    },
}


FITTED_JSON = Path(__file__).with_name("fitted.json")  #: the fit (``fjmpc-lab reproduce gap --fit``)


def stored_fit() -> dict[str, Any]:
    """The stored fit of ``fjmpc_lab.analysis.gap.fit``: its settings, errors, residuals, ranges."""
    return dict(json.loads(FITTED_JSON.read_text(encoding="utf-8")))


#: the fitted preset: the hardware preset with the fit's settings
REALISM["fitted"] = {**REALISM["hardware"], **stored_fit()["settings"]}


def _attr(name: str) -> str:
    return name.split(".", 1)[-1]


@dataclass(frozen=True)
class Realism:
    """The true plant, the measurement chain and the impact model (defaults: the ideal twin).

    Attributes:
        M, B, K, d_q, d_theta, mgl: the true plant's parameters (``plant.*``, units of
            ``JointParams``); None: the model's value.
        coulomb: motor-side Coulomb friction τ_c of the plant [N·m] (``plant.coulomb``).
        stiction: the gear sticks (``plant.stiction``): the LuGre-type friction of
            ``fjmpc_lab.engine.friction`` with τ_c = ``coulomb``, breakaway 1.5·τ_c, in place of
            τ_c·tanh(θ̇/v_s); single runs only (not batches, sweeps or the collision impact).
        mu_load: with ``stiction``, the growth μ_L of the friction level with |τ|.
        link_mode: a structural mode of the link f_s [Hz] (``plant.link_mode``; 0: rigid), a
            share ``link_share`` of M beyond a spring of damping ratio ``link_zeta``
            (``fjmpc_lab.engine.plant``); single runs only.
        encoder_bits: encoder counts 2^bits per link revolution, both encoders; 0: exact.
        tau_noise: std of the torque sensor's white noise [N·m].
        tau_offset: the torque sensor's zero error [N·m].
        dtau: how τ̇ is measured: "exact", "difference" or "filtered".
        dtau_cutoff: cutoff of the τ̇ low-pass [Hz] (for "filtered").
        tau_cutoff: the torque sensor's bandwidth [Hz], a first-order low-pass; 0: unlimited.
        q_from: "encoder" (a link encoder) or "torque" (q = θ − τ/K from the motor side).
        delay: whole periods between measurement and applied torque.
        seed: seed of the noise generator.
        impact: "pulse" (prescribed torque) or "collision" (the pendulum as a body).
    """

    M: float | None = None
    B: float | None = None
    K: float | None = None
    d_q: float | None = None
    d_theta: float | None = None
    mgl: float | None = None
    coulomb: float = 0.0
    stiction: bool = False
    mu_load: float = 0.05
    link_mode: float = 0.0
    link_share: float = 0.5
    link_zeta: float = 0.02
    encoder_bits: int = 0
    tau_noise: float = 0.0
    tau_offset: float = 0.0
    dtau: str = "exact"
    dtau_cutoff: float = 50.0
    tau_cutoff: float = 0.0
    q_from: str = "encoder"
    delay: int = 0
    seed: int = 0
    impact: str = "pulse"

    def __post_init__(self) -> None:
        for name in NAMES:
            attr = _attr(name)
            value = getattr(self, attr)
            if value is not None or attr not in PLANT_FIELDS:
                object.__setattr__(self, attr, check(name, value))
        if self.stiction and not self.coulomb:
            raise ParameterError("plant.stiction", "false unless plant.coulomb > 0 (its Coulomb level)", True)
        if self.stiction and self.impact == "collision":
            raise ParameterError(
                "plant.stiction", "false with impact=collision (its integrator has no bristle state)", True
            )
        if self.link_mode and self.impact == "collision":
            raise ParameterError(
                "plant.link_mode", "0 with impact=collision (its stepper has no load state)", self.link_mode
            )

    def gear_friction(self) -> GearFriction | None:
        """The sticking gear friction of ``stiction`` (τ_c = ``coulomb``, τ_s = 1.5 τ_c), or None."""
        if not self.stiction:
            return None
        return GearFriction(tau_c=self.coulomb, tau_s=1.5 * self.coulomb, mu_load=self.mu_load)

    def link(self) -> tuple[float, float, float] | None:
        """The link's structural mode (f_s [Hz], share ρ, damping ratio ζ_s), or None for a rigid link."""
        return (self.link_mode, self.link_share, self.link_zeta) if self.link_mode else None

    @property
    def single_only(self) -> str | None:
        """The registry name of a setting batches cannot step (they have no state for it), or None."""
        if self.stiction:
            return "plant.stiction"
        if self.link_mode:
            return "plant.link_mode"
        if self.tau_cutoff:
            return "sensor.tau_cutoff"
        if self.q_from != "encoder":
            return "sensor.q_from"
        return None

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any]) -> Realism:
        """A Realism from values of registry names (``{"plant.K": 300.0, "seed": 3}``)."""
        unknown = set(settings) - set(NAMES)
        if unknown:
            raise ParameterError(sorted(unknown)[0], "one of " + ", ".join(NAMES))
        return cls(**{_attr(n): v for n, v in settings.items()})

    def settings(self) -> dict[str, Any]:
        """Its values by registry name (None for a plant parameter equal to the model's)."""
        return {name: getattr(self, _attr(name)) for name in NAMES}

    def replace(self, settings: Mapping[str, Any]) -> Realism:
        """A copy with the values of ``settings`` (registry names) changed."""
        return Realism.from_settings({**self.settings(), **settings})

    def true_joint(self, model: JointParams) -> JointParams:
        """The plant's parameters: the model's, with each set ``plant.*`` replacing its own."""
        diff = {f: getattr(self, f) for f in PLANT_FIELDS if getattr(self, f) is not None}
        return dataclasses.replace(model, **diff) if diff else model

    @property
    def sensors_ideal(self) -> bool:
        """The controller measures the true state and τ = K(θ − q), τ̇ = K(θ̇ − q̇) exactly, at once."""
        return (
            not self.encoder_bits
            and not self.tau_noise
            and not self.tau_offset
            and self.dtau == "exact"
            and not self.delay
            and not self.tau_cutoff
            and self.q_from == "encoder"
        )

    @property
    def ideal(self) -> bool:
        """The ideal twin: no ``plant.*`` set, sensors ideal, the impact as a pulse."""
        return self == Realism()


def make_realism(preset: str = "ideal", overrides: Mapping[str, Any] | None = None) -> Realism:
    """The preset ``REALISM[preset]`` with ``overrides`` (registry names) applied after it."""
    preset = check("realism", preset)
    return Realism.from_settings({**REALISM[preset], **(overrides or {})})


__all__ = ["NAMES", "PLANT_FIELDS", "REALISM", "Realism", "make_realism"]
