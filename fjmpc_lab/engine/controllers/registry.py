"""The controllers by name: one registry that every list of controllers is read from.

``register(cls)`` adds a ``Controller`` class under ``cls.name``; what the rest of the
package knows about a controller is read from its class attributes (see ``Controller``):
``CONTROLLERS`` (the classes, in registration order), ``PRESETS`` (its Table I ``Gains``),
``USES`` (the gains the lab enables for it), ``SP_LAW_USERS``, ``mpc_structures()`` (the
feasibility map), ``color``, ``paper_table2``, ``has_qp`` and ``stepped_alone`` (no array law,
or state between steps). The dicts and views are
updated in place by ``register``/``unregister``, so a module that imported them sees a
controller registered later.

Adding a controller: a new module with its ``Controller`` subclass (``compute`` and, for
batches and the lab's scheduler to step its runs together, its ``array_law``), and its
``register(...)`` line in ``fjmpc_lab/engine/controllers/__init__.py``;
``fjmpc_lab.runs.conformance.check_controller`` checks that every path runs it alike.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Set
from typing import TYPE_CHECKING

from fjmpc_lab.engine.controllers.arrays import stepped_alone_because
from fjmpc_lab.engine.params import GAIN_FIELDS, Gains, JointParams
from fjmpc_lab.errors import ParameterError

if TYPE_CHECKING:
    from fjmpc_lab.engine.controllers.base import Controller

#: the registered classes by name, in registration order (the order of every list shown)
CONTROLLERS: dict[str, type[Controller]] = {}
#: each controller's Table I gains
PRESETS: dict[str, Gains] = {}
#: the ``Gains`` fields each controller reads
USES: dict[str, frozenset[str]] = {}


def register(cls: type[Controller]) -> type[Controller]:
    """Add ``cls`` under ``cls.name`` after checking its class attributes; returns ``cls``.

    Raises:
        ValueError: the name is taken, a declared gain is not a ``Gains`` field, or a
            controller that keeps state between steps has an array law (a batch keeps its
            law between the lab's ticks while its runners may step alone: it must hold no state).
        ParameterError: a preset value is out of its range.
    """
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name or name != name.strip():
        raise ValueError(f"{cls.__name__}.name must be a non-empty name, got {name!r}")
    if name in CONTROLLERS:
        raise ValueError(f"a controller named {name!r} is registered already ({CONTROLLERS[name].__name__})")
    for what, fields in (("preset", set(cls.preset)), ("uses", set(cls.uses))):
        unknown = fields - GAIN_FIELDS
        if unknown:
            raise ValueError(f"{cls.__name__}.{what} names {sorted(unknown)}, not fields of Gains")
    if cls.mpc_structure is not None and not cls.has_qp:
        raise ValueError(f"{cls.__name__} has an mpc_structure but has_qp is False")
    if not cls.stateless and cls.array_law is not None:
        raise ValueError(
            f"{cls.__name__} keeps state between steps (stateless = False) and so cannot have an array_law"
        )
    gains = Gains(**cls.preset)
    CONTROLLERS[name] = cls
    PRESETS[name] = gains
    USES[name] = frozenset(cls.uses)
    return cls


def unregister(name: str) -> None:
    """Remove the controller ``name`` (tests register their own and remove them after)."""
    for table in (CONTROLLERS, PRESETS, USES):
        table.pop(name, None)


def controller_class(name: str) -> type[Controller]:
    """The class registered as ``name``, else ParameterError listing the names."""
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise ParameterError("controller", "one of " + ", ".join(CONTROLLERS), name)
    return cls


def make_controller(name: str, joint: JointParams | None = None, gains: Gains | None = None) -> Controller:
    """Controller ``name`` for ``joint`` (the paper's if None) with ``gains`` (its Table I preset if None)."""
    cls = controller_class(name)
    gains = gains or PRESETS[name]
    return cls.variant(gains)(joint or JointParams(), gains)


def controller_names() -> tuple[str, ...]:
    """Names of the registered controllers, now (what the lab's controller dropdown offers)."""
    return tuple(CONTROLLERS)


class NameView(Set[str]):
    """The registered controllers whose class satisfies ``test``, read at each use."""

    def __init__(self, test: Callable[[type[Controller]], bool], doc: str) -> None:
        self._test = test
        self.__doc__ = doc

    def __contains__(self, name: object) -> bool:
        cls = CONTROLLERS.get(name) if isinstance(name, str) else None
        return cls is not None and self._test(cls)

    def __iter__(self) -> Iterator[str]:
        return iter([n for n, c in CONTROLLERS.items() if self._test(c)])

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def __repr__(self) -> str:
        return f"NameView({list(self)})"


#: the controllers that run the SP law (their SP eigen separation is their own)
SP_LAW_USERS = NameView(lambda c: c.uses_sp_law, "controllers that run the link-side law (10) and the SP split")
#: the controllers that solve a QP every step
QP_USERS = NameView(lambda c: c.has_qp, "controllers that solve a QP every step")


def stepped_alone(name: str) -> bool:
    """Whether batches step the runs of ``name`` one by one through ``compute``: its class has no
    ``array_law``, keeps state between steps (``stateless = False``) or overrides ``compute``
    below its array law (``arrays.stepped_alone_because``)."""
    return stepped_alone_because(controller_class(name)) is not None


def has_qp(name: str) -> bool:
    """Whether the registered controller ``name`` solves a QP each step (False if unknown)."""
    return name in QP_USERS


def mpc_structures() -> tuple[str, ...]:
    """The controllers with an MPC structure, in the order of the feasibility map (Fig. 4)."""
    with_mpc = [(c.mpc_structure.order, i, n) for i, (n, c) in enumerate(CONTROLLERS.items()) if c.mpc_structure]
    return tuple(n for _, _, n in sorted(with_mpc))


def color(name: str) -> str:
    """The figures' colour of controller ``name`` (grey if it is not registered)."""
    cls = CONTROLLERS.get(name)
    return cls.color if cls is not None else "tab:gray"


def paper_table2(name: str) -> tuple[float, float, str]:
    """The paper's Table II row of ``name``: position RMSE [rad], velocity RMSE [rad/s], remark.

    NaN for a controller the paper does not have.
    """
    cls = CONTROLLERS.get(name)
    if cls is None or cls.paper_table2 is None:
        return (float("nan"), float("nan"), "-" if cls is None else cls.paper_note)
    pos, vel = cls.paper_table2
    return (pos, vel, cls.paper_note)


__all__ = [
    "CONTROLLERS",
    "PRESETS",
    "QP_USERS",
    "SP_LAW_USERS",
    "USES",
    "NameView",
    "color",
    "controller_class",
    "controller_names",
    "has_qp",
    "make_controller",
    "mpc_structures",
    "paper_table2",
    "register",
    "stepped_alone",
    "unregister",
]
