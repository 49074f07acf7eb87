"""The *Robot* choice of a tab and, for an arm, its controls, scene and plots.

*Robot*: ``joint`` (the lab as it was: the single joint, every folder below) or an arm
(``arm-2``, ``arm-3``). Choosing an arm builds an ``ArmSession`` on the tab's work queue,
hands it to the tab's ``LabSession`` (``set_robot``: from the next tick the scheduler
steps the arm, in the tab's fair share, and the joint waits), hides the joint's folders
and scene, and shows the *Arm* folder, the arm drawn from its URDF and a plots tab of its
own; choosing ``joint`` again removes the arm's scene and tab and the joint goes on.

Every input here is checked raw by the server's gate before viser sees it (``validators``,
given to the gate with the joint panel's at build time: the inputs of all three joints are
built once, those beyond an arm's n hidden and refused) and again by the arm session; a
refused value is one notification naming the parameter and its range, and the input is
put back. The frame work (scene, plots) runs in the scheduler's tick (``tick``) under
``_view_lock``, which the robot switch also holds while it builds or removes the views.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from fjmpc_lab.app.infra.viser_adapter import handle_id, send_download
from fjmpc_lab.app.infra.workers import Mailbox
from fjmpc_lab.app.views.arm_plots import ArmPlots, eigen_text
from fjmpc_lab.app.views.arm_scene import ArmScene
from fjmpc_lab.app.views.panels import ControlPanel
from fjmpc_lab.app.views.scene import JointScene
from fjmpc_lab.engine.params import PRESETS
from fjmpc_lab.engine.references import REFERENCES
from fjmpc_lab.engine.specs import SPECS
from fjmpc_lab.errors import FjmpcLabError, ParameterError
from fjmpc_lab.session.arm_session import (
    MAX_JOINTS,
    PAYLOAD_MAX,
    PAYLOAD_STEP,
    STRIKE_FORMS,
    ArmSession,
    arm_controllers,
    check_robot,
    col,
    pendulum_phi,
    robot_names,
)
from fjmpc_lab.session.controls import check_click, one_of
from fjmpc_lab.session.lab_session import LabSession

PER_JOINT = ("amplitude", "K", "B", "tau_max")  #: the per-joint sliders, in each joint's folder
_LABELS = {"amplitude": "Amplitude A", "K": "Stiffness K", "B": "Motor inertia B", "tau_max": "Torque limit τ_max"}
JOINT_NAMES = tuple(f"joint {i}" for i in range(1, MAX_JOINTS + 1))
#: the arm controllers offered before the registry lands (then refused: "not installed yet")
FIVE = ("motor-pd", "sp", "mpc-fast", "mpc-slow", "mpc-full")
NOT_YET = (
    "<small>On the arm: the controls below, the pendulum strike on the last link (*Release pendulum*), "
    "a push on it (*Push at the tip*), the arm's own plots tab (*Arm joint*, with the eigenvalues of the "
    "arm linearised where it is) and its CSV. Compare mode, lessons, the lab report, the Analysis tab and "
    "the wall are the single joint's, **not on the arm yet** (choose *joint* for them).</small>"
)


class ArmPanel:
    """The Robot folder and the Arm folder of one tab, in the current GUI container.

    Args:
        client: the tab.
        session: the tab's lab session (its ``arm`` is the arm being run).
        mailbox: the tab's work queue.

    The lab sets, once they are built: ``panel`` (the joint's control panel: its folders are
    hidden on an arm, refusals go through it, and it carries this panel's validators to the
    gate: ``attach``), ``joint_scene`` (hidden on an arm) and ``plots_panel`` (where the
    arm's plots tab goes).
        arm_options: passed to every ``ArmSession`` (tests: a stand-in controller factory).
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        session: LabSession,
        mailbox: Mailbox,
        *,
        arm_options: dict[str, Any] | None = None,
    ) -> None:
        self.client, self.session, self.mailbox = client, session, mailbox
        self.panel: ControlPanel | None = None
        self.names: dict[str, str] = {}  # uuid -> input name (for the refusals' notices)
        self.arm_options = dict(arm_options or {})
        self.joint_scene: JointScene | None = None  # set by the lab once built
        self.plots_panel: Any = None
        self.validators: dict[str, Callable[[Any], Any]] = {}
        self.inputs: dict[str, Any] = {}
        self._view_lock = threading.Lock()
        self._view: tuple[ArmSession, ArmScene, ArmPlots, Any] | None = None
        self._eigen_at: tuple[Any, np.ndarray] | None = None  # (controller and version, q) of the last eigenvalues
        self.exaggeration = 10.0
        gui = client.gui
        with gui.add_folder("Robot"):
            self.robot: Any = gui.add_dropdown(
                "Robot",
                robot_names(),
                initial_value="joint",
                hint="joint: the paper's single joint; arm-2 / arm-3: n flexible joints with M(q), C(q, q̇), g(q)",
            )
            self._bind(self.robot, "robot", check_robot, lambda v: self._queue("robot", lambda: self._on_robot(v)))
            self.note = gui.add_markdown("<small>The single joint of the paper (Table I).</small>")
        self.folder = gui.add_folder("Arm", visible=False)
        controllers = arm_controllers() or FIVE
        with self.folder:
            gui.add_markdown(NOT_YET)
            self._choice(
                "controller", "Arm controller", controllers, "mpc-fast", "the five controllers, per joint torque limits"
            )
            self._choice("reference", "Arm reference", tuple(REFERENCES), "septic", "every joint its own amplitude")
            self.pause = self._button("Pause", lambda: self._set("paused", not self._arm_value("paused", False)))
            self.reset = self._button("Reset", self._on_reset)
            self.strike = self._button(
                "Release pendulum",
                self._on_strike,
                "it swings down and strikes the last link's far end (1 kg on 0.5 m, from 0.6 rad)",
            )
            self._choice(
                "strike_form",
                "Strike",
                STRIKE_FORMS,
                "pulse",
                "pulse: the impulse a free arm would receive, prescribed; collision: the pendulum a body",
            )
            lo, hi, step = SPECS["tau_push"].slider or (-50.0, 50.0, 0.5)
            self._slider(
                "push",
                "Push at the tip [N·m]",
                lo,
                hi,
                step,
                0.0,
                "a known force on the last link's far end, this torque about the last joint, from now on; 0: none",
            )
            self._choice("plot_joint", "Plot joint", JOINT_NAMES, JOINT_NAMES[1], "the joint the Arm joint plots show")
            self._slider(
                "payload",
                "Payload at the tip [kg]",
                0.0,
                PAYLOAD_MAX,
                PAYLOAD_STEP,
                0.0,
                "a point mass at the last link's end",
            )
            self.joint_folders = []
            for i in range(1, MAX_JOINTS + 1):
                folder = gui.add_folder(f"Joint {i}")
                self.joint_folders.append(folder)
                with folder:
                    for base in PER_JOINT:
                        spec = SPECS[base]
                        lo, hi, step = spec.slider or (spec.lo, spec.hi, 0.0)
                        default = 0.26 if base == "amplitude" else float(spec.default or lo)
                        unit = f" [{spec.unit}]"
                        label = f"{_LABELS[base]} (joint {i}){unit}"
                        self._slider(f"{base}.{i}", label, lo, hi, step, default, f"joint {i}; {spec.hint}")
            self.eigen = self._button("Eigenvalues where the arm is now", lambda: self.request_eigen(now=True))
            self.export = self._button("Export arm run as CSV", self._on_export)

    def attach(self, panel: ControlPanel, joint_scene: JointScene, plots_panel: Any) -> None:
        """Join the joint's panel (its gate validators and refusals), scene and plots panel."""
        self.panel, self.joint_scene, self.plots_panel = panel, joint_scene, plots_panel
        panel.validators.update(self.validators)
        panel._names.update(self.names)
        panel.refresh_other = self._refresh_one

    def _refuse(self, message: str, key: str = "") -> None:
        if self.panel is not None:
            self.panel.refuse(message, key)

    # ---- building ----------------------------------------------------------------------

    def _bind(self, h: Any, name: str, check: Callable[[Any], Any], apply: Callable[[Any], None]) -> None:
        uuid = handle_id(h)
        self.validators[uuid] = check
        self.names[uuid] = name  # (its refusals are named and the input put back: ``_refresh_one``)
        self.inputs[name] = h

        async def on_update(event: viser.GuiEvent) -> None:
            if event.client is None:  # set from code (``refresh``)
                return
            apply(h.value)

        h.on_update(on_update)

    def _arm_check(self, name: str, wire: Callable[[Any], Any]) -> Callable[[Any], Any]:
        """The raw check of an arm input: the arm session's, typed as the input sends it."""

        def check(raw: Any) -> Any:
            arm = self.session.arm
            if arm is None:
                raise ParameterError("robot", "an arm (arm-2 or arm-3) for the Arm controls", "joint")
            return wire(arm.check_value(name, raw))

        return check

    def _choice(self, name: str, label: str, options: tuple[str, ...], initial: str, hint: str) -> None:
        h = self.client.gui.add_dropdown(label, options, initial_value=initial, hint=hint)
        check: Callable[[Any], Any]
        if name == "plot_joint":

            def check(raw: Any) -> Any:
                arm = self.session.arm
                n = arm.n if arm is not None else 0
                return one_of("plot_joint", JOINT_NAMES[:n])(raw)

            apply: Callable[[Any], None] = lambda v: self._set("plot_joint", JOINT_NAMES.index(v) + 1)  # noqa: E731
        else:
            check = self._arm_check(name, str)
            apply = lambda v: self._set(name, v)  # noqa: E731
        self._bind(h, name, check, apply)

    def _slider(self, name: str, label: str, lo: float, hi: float, step: float, value: float, hint: str) -> None:
        h = self.client.gui.add_slider(label, min=lo, max=hi, step=step, initial_value=value, hint=hint)
        self._bind(h, name, self._arm_check(name, float), lambda v: self._set(name, v))

    def _button(self, label: str, action: Callable[[], None], hint: str | None = None) -> Any:
        h = self.client.gui.add_button(label, hint=hint)
        uuid = handle_id(h)
        self.validators[uuid] = check_click
        self.names[uuid] = label

        async def on_click(_event: Any) -> None:
            self._queue("arm:" + label, action)

        h.on_click(on_click)
        return h

    def _queue(self, key: str, job: Callable[[], None]) -> None:
        """``job`` on the tab's work queue; an error is a notice (one line), never a traceback."""

        def run() -> None:
            try:
                job()
            except FjmpcLabError as exc:
                self._refuse(str(exc), key)
                self.refresh()
            except Exception as exc:
                self._refuse(f"{type(exc).__name__}: {exc}"[:300], key)
                self.refresh()

        if not self.mailbox.put(key, run):
            self._refuse("too many changes at once: this one was dropped, please retry")

    # ---- applying ----------------------------------------------------------------------

    def _arm_value(self, name: str, default: Any) -> Any:
        arm = self.session.arm
        return default if arm is None else arm.value(name)

    def _set(self, name: str, value: Any) -> None:
        def job() -> None:
            arm = self.session.arm
            if arm is None:
                raise ParameterError("robot", "an arm (arm-2 or arm-3) for the Arm controls", "joint")
            arm.set_value(name, value)
            # show what the change changed elsewhere (a reference's amplitudes, Pause's label), not
            # the input that sent it: rewriting it could clobber a value still in flight
            self.refresh(tuple(n for n in self.inputs if n != name))

        self._queue("arm-set:" + name, job)

    def _on_strike(self) -> None:
        arm = self.session.arm
        if arm is None:
            raise ParameterError("robot", "an arm (arm-2 or arm-3) for its pendulum", "joint")
        arm.release_pendulum()

    def _on_reset(self) -> None:
        arm = self.session.arm
        if arm is not None:
            arm.reset()
            self.refresh()

    def _on_export(self) -> None:
        arm = self.session.arm
        if arm is None:
            raise ParameterError("robot", "an arm (arm-2 or arm-3) to export its run", "joint")
        send_download(self.client, [(f"fjmpc_lab_{arm.name}_run.csv", arm.csv_bytes())])

    def _on_robot(self, name: str) -> None:
        """Switch the tab's Robot (on the work queue): the session first, then the views."""
        self.session.set_robot(name, **self.arm_options)
        arm = self.session.arm
        with self._view_lock:
            old, self._view = self._view, None
            if old is not None:
                old[1].remove()
                old[3].remove()
            if arm is not None:
                scene = ArmScene(self.client, arm.segments)
                tab = self.plots_panel.add_tab("Arm joint") if self.plots_panel is not None else None
                with tab if tab is not None else contextlib.nullcontext():
                    plots = ArmPlots(self.client)
                self._view = (arm, scene, plots, tab if tab is not None else _Removable())
        on_arm = arm is not None
        if self.joint_scene is not None:
            self.joint_scene.set_visible(not on_arm)
        for folder in self.panel.folders if self.panel is not None else ():
            folder.visible = not on_arm
        self.folder.visible = on_arm
        if arm is not None:
            for i, folder in enumerate(self.joint_folders):
                folder.visible = i < arm.n
            self.inputs["plot_joint"].options = JOINT_NAMES[: arm.n]
            torque = ", ".join(f"{t:g}" for t in arm.params.tau_max)
            self.note.content = (
                f"<small>**{arm.name}**: {arm.n} flexible joints ({', '.join(s.name for s in arm.segments)}), "
                f"links from its URDF; τ_max = {torque} N·m.</small>"
            )
        else:
            self.note.content = "<small>The single joint of the paper (Table I).</small>"
        self.refresh()

    def _refresh_one(self, name: str) -> None:
        if name in self.inputs:
            self.refresh((name,))

    def refresh(self, names: tuple[str, ...] | None = None) -> None:
        """Show the arm session's values (those of ``names``, all if None) and the Robot."""
        arm = self.session.arm
        if self.robot.value != self.session.robot:
            self.robot.value = self.session.robot
        if arm is None:
            return
        label = "Resume" if arm.paused else "Pause"
        if self.pause.label != label:
            self.pause.label = label
        for name, h in self.inputs.items():
            if name == "robot" or (names is not None and name not in names):
                continue
            try:
                v = arm.value(name)
            except FjmpcLabError:  # a joint this arm does not have: its input is hidden
                continue
            if name == "plot_joint":
                v = JOINT_NAMES[v - 1]
            if h.value != v:
                h.value = v

    # ---- frames (the scheduler's tick) -------------------------------------------------------

    def active(self) -> bool:
        """The Robot is an arm and its views are built (the tick draws the arm, not the joint)."""
        view = self._view
        return view is not None and view[0] is self.session.arm

    def update_scene(self) -> None:
        """Move the arm to its newest logged state."""
        with self._view_lock:
            view = self._view
            if view is None:
                return
            arm, scene = view[0], view[1]
            row = arm.newest()
            if row is None:
                return
            n = arm.n
            q = [row[col("q", i)] for i in range(1, n + 1)]
            th = [row[col("theta", i)] for i in range(1, n + 1)]
            qd = [row[col("q_d", i)] for i in range(1, n + 1)]
            pendulum = (float(row[0]), arm.pendulum_release_t, arm.pendulum.release_angle, pendulum_phi(arm))
            scene.update(q, th, qd, self.session.exaggeration, arm.payload, pendulum)  # type: ignore[arg-type]

    def update_plots(self) -> bool:
        """Send the plotted joint's newest window; False if nothing was sent."""
        with self._view_lock:
            view = self._view
            return False if view is None else view[2].update(view[0])

    def request_eigen(self, *, now: bool = False) -> None:
        """Queue the eigenvalues at the arm's present configuration (on the tab's worker, off the loop):
        ``now`` (the button), or if the controller or a setting changed since the last. Not as the arm
        moves: one costs up to ~0.1 s of CPU (MPC-fast's three QPs built and differentiated), which
        thirty tabs once a second would take from the loop."""
        view = self._view
        if view is None:
            return
        arm = view[0]
        with arm.lock:
            row = arm.history.newest()
            q0 = np.zeros(arm.n) if row is None else np.array([row[col("q", i)] for i in range(1, arm.n + 1)])
            key = (arm.controller_name, arm.version)
            plant, name = arm.arm, arm.controller_name
        last = self._eigen_at
        if not now and last is not None and last[0] == key:
            return
        self._eigen_at = (key, q0)

        def job() -> None:
            try:
                text = eigen_text(plant, name, PRESETS[name], q0)
            except Exception as exc:  # the analysis must never take the tab down
                text = f"*Eigenvalues not available here: {type(exc).__name__}: {exc}*"[:300]
            with self._view_lock:
                if self._view is view:
                    view[2].eigen.content = text

        self.mailbox.put("arm-eigen", job)

    def status(self) -> str:
        """The status line of the arm."""
        arm = self.session.arm
        if arm is None:
            return ""
        if arm.stop_reason:
            state = f"<span style='color:#c60'>**stopped**: {arm.stop_reason} (press Reset)</span>"
        elif arm.paused:
            state = "**paused**"
        else:
            state = "running at 1×"
        return f"**t = {arm.t:8.3f} s** · {arm.name} · {arm.controller_name} · {state}"

    def close(self) -> None:
        """The tab is gone: the arm stops and is dropped (its views go with the client)."""
        with self._view_lock:
            self._view = None
        arm, self.session.arm = self.session.arm, None
        if arm is not None:
            arm.close()


class _Removable:
    def remove(self) -> None:
        pass
