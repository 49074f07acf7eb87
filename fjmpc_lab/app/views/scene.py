"""The 3D joint as it is built, in one client's scene (z up, the joint axis is z).

Static: floor grid, base, transparent motor housing, the shaft of the elastic element,
the pendulum's stand. Moving, all boxes of one batched mesh so a whole frame is a single
message: the rotor bar and its marker (angle θ, drawn as q + X·(θ − q) with the
exaggeration X), four spokes along the elastic element twisted from θ to q, the link with
its end load (angle q), a transparent ghost of the desired link (q_d), and the pendulum
(rod and bob) that is released against the link end. The motor torque τ_m is an arrow at
the housing rim, its length ∝ τ_m/τ_max, red when the command hits the limit.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from fjmpc_lab.app.infra.viser_adapter import push
from fjmpc_lab.engine.disturbances import PendulumImpact

Z_ROTOR, Z_LINK = 0.20, 0.56  # heights of the rotor bar and the link [m]
L_LINK = 0.8  # drawn link length [m]
W_LINK, W_WALL = 0.06, 0.03  # drawn widths of the link and of the wall [m]
L_PEND = 0.42  # drawn pendulum arm [m]
N_SPOKES = 4
CAMERA = ((1.05, 1.3, 0.9), (0.38, -0.05, 0.42))  # the view of the joint: position and look-at [m]
ARROW_STEP = 5e-4  # smallest change of the torque arrow's length that is drawn [m] (half a pixel or less)
_PIVOT = np.array([L_LINK, -0.11, Z_LINK + L_PEND])  # pendulum pivot, bob touches the link end at q = 0

# instance: (scale x, y, z), colour, opacity
_PARTS = (
    ("rotor", (0.26, 0.045, 0.035), (200, 120, 40), 1.0),
    ("rotor_mark", (0.05, 0.05, 0.06), (240, 200, 60), 1.0),
    *((f"spoke{i}", (0.11, 0.018, 0.018), (150, 150, 220), 1.0) for i in range(N_SPOKES)),
    ("link", (L_LINK, 0.06, 0.06), (70, 130, 200), 1.0),
    ("load", (0.12, 0.12, 0.12), (40, 80, 150), 1.0),
    ("ghost", (L_LINK, 0.06, 0.06), (60, 200, 90), 0.28),
    ("ghost_load", (0.12, 0.12, 0.12), (60, 200, 90), 0.28),
    ("rod", (0.015, 0.015, L_PEND), (120, 120, 120), 1.0),
    ("bob", (0.09, 0.09, 0.09), (190, 50, 60), 1.0),
)
_INDEX = {name: i for i, (name, *_rest) in enumerate(_PARTS)}


def _turning() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights of (θ_vis, q, q_d) in the angle of each part turning about z, its radius and height [m]."""
    rows: list[tuple[str, tuple[float, float, float], float, float]] = [
        ("rotor", (1, 0, 0), 0.0, Z_ROTOR),
        ("rotor_mark", (1, 0, 0), 0.11, Z_ROTOR + 0.01),
    ]
    for s in range(N_SPOKES):  # twisted from θ_vis at the rotor to q at the link
        frac = (s + 1) / (N_SPOKES + 1)
        rows.append((f"spoke{s}", (1 - frac, frac, 0), 0.055, Z_ROTOR + frac * (Z_LINK - Z_ROTOR)))
    rows += [
        ("link", (0, 1, 0), 0.5 * L_LINK, Z_LINK),
        ("load", (0, 1, 0), L_LINK, Z_LINK),
        ("ghost", (0, 0, 1), 0.5 * L_LINK, Z_LINK),
        ("ghost_load", (0, 0, 1), L_LINK, Z_LINK),
    ]
    assert [_INDEX[name] for name, *_ in rows] == list(range(len(rows)))  # they come first in _PARTS
    return tuple(np.array([row[i] for row in rows], dtype=float) for i in (1, 2, 3))  # type: ignore[return-value]


_TURN_W, _TURN_R, _TURN_Z = _turning()
_N_TURN = len(_TURN_R)


def _cube() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=np.float32)
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],
        dtype=np.uint32,
    )
    return v, f


def pendulum_angle(t: float, t_release: float | None, phi0: float) -> float:
    """Drawn pendulum angle from the vertical [rad] at simulated time ``t`` [s].

    Held aside at φ₀ until released; swings down in its ``PendulumImpact.swing_time`` (hits the link end at
    0), bounces back twice, decaying, hangs, and is lifted back to φ₀ after 4 s.
    """
    if t_release is None or t < t_release:
        return phi0
    s = t - t_release
    T = PendulumImpact(release_angle=phi0).swing_time if phi0 > 0 else 0.0
    if s < T:
        return phi0 * math.cos(0.5 * math.pi * s / T)
    s -= T
    if s < 2.0:
        return 0.35 * phi0 * abs(math.sin(math.pi * s / 0.7)) * math.exp(-1.5 * s)
    if s < 4.0:
        return 0.0
    return phi0 * min(1.0, s - 4.0)


class JointScene:
    """The joint in ``client.scene``; ``update`` moves it (one message per call, plus the arrow)."""

    def __init__(self, client: viser.ClientHandle) -> None:
        sc = client.scene
        self._nodes: list = []  # the joint's static nodes (hidden while the Robot is an arm)
        sc.set_up_direction("+z")
        sc.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5, position=(0.3, 0.0, 0.0))
        self._nodes.append(
            sc.add_box("/base", dimensions=(0.5, 0.5, 0.06), color=(60, 60, 66), position=(0.0, 0.0, 0.03))
        )
        self._nodes.append(
            sc.add_cylinder(
                "/housing", radius=0.16, height=0.26, color=(150, 155, 165), opacity=0.3, position=(0.0, 0.0, 0.19)
            )
        )
        self._nodes.append(
            sc.add_cylinder(
                "/shaft",
                radius=0.02,
                height=Z_LINK - Z_ROTOR,
                color=(110, 110, 130),
                position=(0.0, 0.0, 0.5 * (Z_ROTOR + Z_LINK)),
            )
        )
        post = (L_LINK, -0.45, 0.5 * _PIVOT[2])
        self._nodes.append(
            sc.add_box("/stand/post", dimensions=(0.04, 0.04, _PIVOT[2]), color=(90, 90, 90), position=post)
        )
        self._nodes.append(
            sc.add_box(
                "/stand/beam", dimensions=(0.04, 0.34, 0.04), color=(90, 90, 90), position=(L_LINK, -0.28, _PIVOT[2])
            )
        )
        self._nodes.append(sc.add_label("/labels/motor", "motor θ (rotor)", position=(0.0, -0.25, Z_ROTOR)))
        # left of the joint: on a 1280-px screen the plots panel covers the right of the scene
        self._nodes.append(
            sc.add_label("/labels/spring", "elastic element θ − q", position=(0.0, -0.3, 0.5 * (Z_ROTOR + Z_LINK)))
        )
        self._nodes.append(sc.add_label("/labels/link", "link q, ghost q_d", position=(0.45, 0.12, Z_LINK + 0.08)))
        self._nodes.append(
            sc.add_label("/labels/pendulum", "pendulum", position=tuple(_PIVOT + np.array([0.0, -0.1, 0.05])))
        )
        v, f = _cube()
        n = len(_PARTS)
        self._wxyz = np.zeros((n, 4), dtype=np.float32)
        self._wxyz[:, 0] = 1.0
        self._pos = np.zeros((n, 3), dtype=np.float32)
        self.parts = sc.add_batched_meshes_simple(
            "/joint",
            v,
            f,
            self._wxyz,
            self._pos,
            batched_scales=np.array([p[1] for p in _PARTS], dtype=np.float32),
            batched_colors=np.array([p[2] for p in _PARTS], dtype=np.uint8),
            batched_opacities=np.array([p[3] for p in _PARTS], dtype=np.float32),
            lod="off",
        )
        self.arrow = sc.add_arrows(
            "/torque",
            points=np.zeros((1, 2, 3), dtype=np.float32),
            colors=(240, 150, 30),
            shaft_radius=0.012,
            head_radius=0.03,
            head_length=0.05,
        )
        # compare mode: a thin ghost link per registered controller in its figures' colour,
        # each a little above the last, parked under the floor while not compared
        from matplotlib.colors import to_rgb

        from fjmpc_lab.engine.controllers import controller_names
        from fjmpc_lab.engine.controllers.registry import color

        self.ghost_names = controller_names()
        k = len(self.ghost_names)
        self._gwxyz = np.tile(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), (k, 1))
        self._gpos = np.tile(np.array([0.0, 0.0, -1.0], dtype=np.float32), (k, 1))
        rgb = np.array([[round(255 * c) for c in to_rgb(color(n))] for n in self.ghost_names], dtype=np.uint8)
        self.ghosts = sc.add_batched_meshes_simple(
            "/compare",
            v,
            f,
            self._gwxyz,
            self._gpos,
            batched_scales=np.tile(np.array([L_LINK, 0.025, 0.02], dtype=np.float32), (k, 1)),
            batched_colors=rgb,
            batched_opacities=np.full(k, 0.8, dtype=np.float32),
            lod="off",
            visible=False,
        )
        self._nodes += [self.parts, self.arrow]
        self._compared = False
        self._saturated = False
        self._arrow_length = 0.0  # drawn length of the torque arrow [m] (the arrow starts empty)
        # the Interaction folder's wall, a slab across the link's path (``set_wall``), hidden until used
        self.wall = sc.add_box(
            "/wall", dimensions=(0.5 * L_LINK, W_WALL, 0.3), color=(160, 110, 80), opacity=0.85, visible=False
        )
        self._wall_at: float | None = None
        self._client = client
        client.camera.position, client.camera.look_at = CAMERA

    def poses(self, q: float, theta: float, q_d: float, phi: float, exaggeration: float) -> tuple[np.ndarray, ...]:
        """Instance orientations (n, 4) and positions (n, 3) for the joint angles [rad]."""
        th_vis = q + exaggeration * (theta - q)
        wxyz, pos = self._wxyz.copy(), self._pos.copy()
        # the parts turning about z, each at its angle a = w·(θ_vis, q, q_d), radius r, height z
        a = _TURN_W @ np.array([th_vis, q, q_d])
        wxyz[:_N_TURN, 0], wxyz[:_N_TURN, 3] = np.cos(0.5 * a), np.sin(0.5 * a)
        pos[:_N_TURN, 0], pos[:_N_TURN, 1] = _TURN_R * np.cos(a), _TURN_R * np.sin(a)
        pos[:_N_TURN, 2] = _TURN_Z
        # pendulum: rotation about x by −φ swings the bob towards −y
        c, s_ = math.cos(-0.5 * phi), math.sin(-0.5 * phi)
        down = np.array([0.0, -math.sin(phi), -math.cos(phi)])
        for name, dist in (("rod", 0.5 * L_PEND), ("bob", L_PEND)):
            wxyz[_INDEX[name]] = (c, s_, 0.0, 0.0)
            pos[_INDEX[name]] = _PIVOT + dist * down
        return wxyz, pos

    def update(
        self, q: float, theta: float, q_d: float, phi: float, exaggeration: float, tau_m: float, tau_max: float
    ) -> None:
        """Move the joint: angles [rad], pendulum angle φ [rad], torque τ_m and limit [N·m]."""
        wxyz, pos = self.poses(q, theta, q_d, phi, exaggeration)
        push(self.parts, batched_wxyzs=wxyz, batched_positions=pos)
        frac = max(-1.0, min(1.0, tau_m / tau_max)) if tau_max > 0 else 0.0
        length = 0.35 * frac if abs(frac) > 0.02 else 0.007 * (1 if frac >= 0 else -1)
        if abs(length - self._arrow_length) >= ARROW_STEP:  # (a hold does not resend the same arrow)
            self._arrow_length = length
            pts = np.array([[[0.17, 0.0, Z_ROTOR], [0.17, length, Z_ROTOR]]], dtype=np.float32)
            push(self.arrow, points=pts)
        saturated = abs(tau_m) >= tau_max * (1 - 1e-9)
        if saturated != self._saturated:
            self._saturated = saturated
            color = (230, 30, 30) if saturated else (240, 150, 30)
            self.arrow.colors = np.array([color], dtype=np.uint8)

    def update_compare(self, q: dict[str, float], q_link: float) -> None:
        """Move the compared runs' ghost links to their angles q [rad] (by controller; {} hides
        them). A controller not compared lies inside the drawn link at ``q_link`` [rad], unseen."""
        if bool(q) != self._compared:
            self._compared = bool(q)
            self.ghosts.visible = self._compared
        if not q:
            return
        wxyz, pos = self._gwxyz.copy(), self._gpos.copy()
        for i, name in enumerate(self.ghost_names):
            a = q.get(name)
            lift = 0.045 + 0.022 * i  # each run a little above the last, above the link
            if a is None or a != a:
                a, lift = q_link, 0.0
            wxyz[i] = (math.cos(0.5 * a), 0.0, 0.0, math.sin(0.5 * a))
            pos[i] = (0.5 * L_LINK * math.cos(a), 0.5 * L_LINK * math.sin(a), Z_LINK + lift)
        push(self.ghosts, batched_wxyzs=wxyz, batched_positions=pos)

    def set_wall(self, q_wall: float | None) -> None:
        """Stand the wall of the Interaction folder where the link's side touches it at q = q_wall
        [rad] (None: no wall); sent only when it changes."""
        if q_wall == self._wall_at:
            return
        self._wall_at = q_wall
        if q_wall is None:
            self.wall.visible = False
            return
        s = math.copysign(1.0, q_wall)
        a = q_wall + s * math.atan2(0.5 * W_LINK + 0.5 * W_WALL, 0.75 * L_LINK)  # the link's side meets its face
        self.wall.wxyz = (math.cos(0.5 * a), 0.0, 0.0, math.sin(0.5 * a))
        self.wall.position = (0.75 * L_LINK * math.cos(a), 0.75 * L_LINK * math.sin(a), Z_LINK)
        self.wall.visible = True

    def set_visible(self, visible: bool) -> None:
        """Show or hide the whole joint (the Robot's choice: hidden while an arm is drawn)."""
        for node in self._nodes:
            node.visible = visible
        self.ghosts.visible = visible and self._compared
        self.wall.visible = visible and self._wall_at is not None
        if visible:  # (the arm's view looked elsewhere)
            self._client.camera.position, self._client.camera.look_at = CAMERA
