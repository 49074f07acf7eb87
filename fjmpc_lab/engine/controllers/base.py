"""What every controller is: a name, a preview length, and ``compute`` once per step.

A controller class also declares, as class attributes, everything the rest of the package
needs to know about it (its Table I preset, the gains it reads, whether it runs the SP law
or a QP, whether it keeps state between steps, its law on arrays, its own eigen analysis,
its colour in the figures, its row of the paper's Table II); the registry
(``fjmpc_lab.engine.controllers.registry``) reads them from there.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Hashable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

from fjmpc_lab.engine.params import Gains, JointParams

if TYPE_CHECKING:
    from fjmpc_lab.engine.controllers.arrays import ArrayLaw

STATUS_OK = 0  #: command computed as designed (QP solved, or no QP)
STATUS_FALLBACK = 1  #: the QP failed; a safe command within the limits was applied


#: the reference window handed to ``compute``: rows [q_d, q̇_d, q̈_d, q⃛_d]
RefRows = np.ndarray | Sequence[Sequence[float]]


class ControlOutput(NamedTuple):
    """One step's command [N·m] with its slow and fast components, QP time [s] and status."""

    tau_m: float
    tau_m_slow: float
    tau_m_fast: float
    solve_s: float
    status: int


class MPCStructure(NamedTuple):
    """How a controller's QP enters the real-time feasibility map (paper Fig. 4).

    The map builds the controller for each (N_P, N_C) and times the QP of its ``mpc``
    attribute (a ``CondensedMPC``).

    Attributes:
        model: its prediction model and state, in words (e.g. "fast torque dynamics (19)").
        states: dimension n of the MPC's state z.
        order: place of the structure in the map, 0 first.
    """

    model: str
    states: int
    order: int


class Controller(ABC):
    """A joint controller stepped at the control period Ts of ``joint``.

    ``compute(x, r)`` takes the measurement x = (q, q̇, θ, θ̇, τ, τ̇) (any sequence; ``fjmpc_lab.engine.sensors``:
    τ, τ̇ as the joint torque sensor gives them) and the reference rows
    r[j] = [q_d, q̇_d, q̈_d, q⃛_d] at t_k + j·Ts for j = 0..preview, and returns the command.

    Class attributes (read by ``fjmpc_lab.engine.controllers.registry``):
        name: the name the CLI, the lab and ``simulate`` know it by.
        preset: its Table I gains, as values of ``Gains`` fields (the others keep their defaults).
        uses: the ``Gains`` fields it reads (the lab greys out the others).
        uses_sp_law: it runs the link-side law (10) with the SP torque split (8), (14), so
            the SP eigen analysis describes it.
        has_qp: it solves a QP each step (its QP solve time is a metric).
        mpc_structure: its place in the feasibility map, None for no MPC.
        color: its colour in the figures (a matplotlib colour name).
        paper_table2: the paper's hardware (position RMSE [rad], velocity RMSE [rad/s]) on the
            chirp (Table II), None if the paper has no figures for it.
        paper_note: the paper's remark on that run (e.g. "safety stop"), "-" for none.
        stateless: ``compute`` reads nothing that an earlier step wrote (scratch buffers
            overwritten before they are read, like the MPC's bounds, do not count), so one
            object may serve many runs and the runs may be stepped together. A controller
            that carries something from step to step (an integrator, a filter, a warm start
            it depends on) sets False: batches then build one object per run, refuse runs
            sharing one, and step it run by run through its own ``compute`` (``register``
            refuses an ``array_law`` on it).
        array_law: its law on arrays (an ``ArrayLaw`` subclass, in its own module beside
            ``compute``: ``fjmpc_lab.engine.controllers.arrays``); None, or one inherited past a
            ``compute`` overridden below it: batches and the lab's scheduler step its runs one
            after another through ``compute`` (correct, slower).
        separation: its own eigen separation analysis (paper Sec. IV-A), as the entry point
            "module:function" of a function (joint, gains) → ``Separation`` (it lives in
            ``fjmpc_lab.analysis``, above this layer: imported at use); None: an SP-law user
            is analysed as the SP loop with its gains, any other has none.
    """

    name: ClassVar[str]
    preset: ClassVar[Mapping[str, Any]] = {}
    uses: ClassVar[frozenset[str]] = frozenset()
    uses_sp_law: ClassVar[bool] = False
    has_qp: ClassVar[bool] = False
    mpc_structure: ClassVar[MPCStructure | None] = None
    color: ClassVar[str] = "tab:gray"
    paper_table2: ClassVar[tuple[float, float] | None] = None
    paper_note: ClassVar[str] = "-"
    stateless: ClassVar[bool] = True
    array_law: ClassVar[type[ArrayLaw[Any]] | None] = None
    separation: ClassVar[str | None] = None
    preview: int = 0

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        self.joint = joint
        self.gains = gains

    @classmethod
    def variant(cls, gains: Gains) -> type[Controller]:
        """The class ``make_controller`` builds for ``gains``: this one, or a subclass where a
        setting changes what the law holds (e.g. an observer's state between steps)."""
        return cls

    @classmethod
    def impedance_inertia(cls, joint: JointParams, gains: Gains) -> float | None:
        """The inertia J [kg·m²] with which ω_n sets the link-side stiffness the law asks
        for, K = J·ω_n² [N·m/rad]; None: the law has no link-side stiffness to ask for."""
        return None

    def structure(self) -> Hashable:
        """What runs stepped together by one ``array_law`` must share: the period Ts [s], the
        preview [steps], the first reference row a QP reads and the QP's shape (None here: no QP)."""
        return (self.joint.Ts, self.preview, 0, None)

    @abstractmethod
    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        """Command for the state ``x`` and reference window ``r`` (preview + 1 rows [q_d, q̇_d, q̈_d, q⃛_d])."""
