"""The arm in one client's scene, drawn from its URDF (``engine.arm_urdf``), one message a frame.

Per joint, in one batched mesh: the link at q_i (a bar of the URDF cylinder's length), the
motor's pointer at θ_vis = q_i + X·(θ_i − q_i) beside it (X the exaggeration: the spring's
deflection θ_i − q_i is the angle between pointer and link), a hub, and a transparent
ghost link at q_d,i; at the tip a block that grows with the payload; and the pendulum that
strikes the last link (``engine.arm_strike``), its rod and bob in the same mesh. The arm hangs
from a wall bracket at ``MOUNT`` (the URDFs hang at q = 0 and turn about y).

The pendulum swings in the arm's plane: its pivot l_p above the last link's far end (less the
bob's and the link's radii along the strike's normal n, so that the bob meets the link's side),
on the side the bob comes from (−n: +x on an arm hanging at q = 0), held aside there by φ₀;
it follows the arm until released, then stays where it was let go and swings down in its
swing time (``scene.pendulum_angle``, as the single joint's).
"""

from __future__ import annotations

import math

import numpy as np
import viser

from fjmpc_lab.app.infra.viser_adapter import push
from fjmpc_lab.app.views.scene import pendulum_angle
from fjmpc_lab.engine.arm_urdf import Segment

MOUNT = np.array([0.0, 0.0, 1.05])  # the shoulder's place in the scene [m] (above the floor by the arm's reach)
POINTER = 0.16  # drawn length of a motor pointer [m]
SIDE = 0.07  # the motor pointers lie this far beside the links, towards the viewer, along the axis [m]

_LINK, _POINTER, _HUB, _GHOST = (60, 120, 200), (230, 150, 40), (80, 80, 90), (60, 200, 90)
_ROD, _BOB = (120, 120, 130), (200, 60, 160)
BOB = 0.07  # the bob's drawn size [m]


Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]


def _qmul(a: Quat, b: Quat) -> Quat:
    """The quaternion product a·b (w, x, y, z): b's rotation, then a's."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def _about(axis: Vec, angle: float) -> Quat:
    """The rotation by ``angle`` [rad] about the unit ``axis``."""
    s = math.sin(0.5 * angle)
    return (math.cos(0.5 * angle), s * axis[0], s * axis[1], s * axis[2])


def _rotate(q: Quat, v: Vec) -> Vec:
    """``v`` turned by the unit quaternion ``q`` (v + 2w(u × v) + 2u × (u × v))."""
    w, x, y, z = q
    tx, ty, tz = 2.0 * (y * v[2] - z * v[1]), 2.0 * (z * v[0] - x * v[2]), 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def _add(a: Vec, b: Vec, k: float = 1.0) -> Vec:
    return (a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2])


Plain = list[tuple[Vec, Vec, Vec, Vec, float]]


def plain(segments: tuple[Segment, ...]) -> Plain:
    """Each segment's offset, axis, centre, tip (floats) and 1/|centre|, for ``arm_poses``."""
    out: Plain = []
    for s in segments:
        c = tuple(float(v) for v in s.centre)
        norm = math.sqrt(c[0] ** 2 + c[1] ** 2 + c[2] ** 2) or 1.0
        out.append((_vec(s.offset), _vec(s.axis), _vec(s.centre), _vec(s.tip), 1.0 / norm))
    return out


def _vec(a: np.ndarray) -> Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


def arm_poses(
    segments: tuple[Segment, ...] | Plain, q: np.ndarray, theta: np.ndarray, q_d: np.ndarray, exaggeration: float
) -> tuple[np.ndarray, np.ndarray]:
    """Instance orientations (4n + 1, 4) (w, x, y, z) and positions (4n + 1, 3) [m] in the arm's
    frame (the shoulder at 0): per joint its link at q_i, its motor pointer at θ_vis = q_i +
    X·(θ_i − q_i), its hub, its ghost link at q_d,i; then the tip's block. In plain floats: a
    frame of 13 instances in numpy's small-array calls cost 0.44 ms, 36 times a second per tab."""
    segs = segments if isinstance(segments, list) else plain(segments)
    out_q: list[Quat] = []
    out_p: list[Vec] = []
    R: Quat = (1.0, 0.0, 0.0, 0.0)
    G: Quat = R
    p: Vec = (0.0, 0.0, 0.0)
    pg: Vec = p
    for i, (offset, axis, centre, _tip, inv) in enumerate(segs):
        parent, gparent = R, G
        p, pg = _add(p, _rotate(parent, offset)), _add(pg, _rotate(gparent, offset))
        qi = float(q[i])
        R = _qmul(parent, _about(axis, qi))
        G = _qmul(gparent, _about(axis, float(q_d[i])))
        motor = _qmul(parent, _about(axis, qi + exaggeration * (float(theta[i]) - qi)))
        half = 0.5 * POINTER * inv
        side = _rotate(parent, axis)  # the motors lie beside the links, towards the viewer (−y here)
        out_q += [R, motor, parent, G]
        out_p += [
            _add(p, _rotate(R, centre)),
            _add(_add(p, _rotate(motor, (half * centre[0], half * centre[1], half * centre[2]))), side, -SIDE),
            p,
            _add(pg, _rotate(G, centre)),
        ]
    out_q.append(R)
    out_p.append(_add(p, _rotate(R, segs[-1][3])))
    return np.array(out_q), np.array(out_p)


def _cube() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=np.float32)
    f = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]]
        + [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
        dtype=np.uint32,
    )
    return v, f


class ArmScene:
    """The arm of ``segments`` in ``client.scene`` under ``/arm``; ``update`` moves it, ``remove`` takes it away."""

    def __init__(self, client: viser.ClientHandle, segments: tuple[Segment, ...]) -> None:
        sc = client.scene
        self.segments = segments
        self._plain = plain(segments)
        n = self.n = len(segments)
        reach = sum(float(np.linalg.norm(s.offset)) for s in segments) + float(np.linalg.norm(segments[-1].tip))
        self._nodes = [
            # a pedestal behind the arm's plane, up to a bracket that holds the shoulder
            sc.add_box(
                "/arm/pedestal",
                dimensions=(0.06, 0.06, MOUNT[2] + 0.05),
                color=(175, 175, 182),
                position=(0.0, 0.16, 0.5 * (MOUNT[2] + 0.05)),
            ),
            sc.add_box(
                "/arm/bracket", dimensions=(0.07, 0.16, 0.07), color=(70, 70, 80), position=(0.0, 0.08, MOUNT[2])
            ),
            sc.add_label(
                "/arm/labels/link", "links q (blue), ghost q_d (green)", position=(-0.1, -0.1, MOUNT[2] + 0.12)
            ),
            sc.add_label(
                "/arm/labels/motor",
                "motors θ (orange): their angle to the link is the spring's θ − q, exaggerated",
                position=(-0.45, -0.1, MOUNT[2] - reach - 0.12),
            ),
        ]
        # instances: per joint link, pointer, hub, ghost; then the payload block
        scales, colors, opacity = [], [], []
        for s in segments:
            w = 2.0 * s.radius
            scales += [(w, w, s.length), (0.02, 0.02, POINTER), (1.6 * w, 0.05, 1.6 * w), (w, w, s.length)]
            colors += [_LINK, _POINTER, _HUB, _GHOST]
            opacity += [1.0, 1.0, 1.0, 0.3]
        scales.append((0.06, 0.06, 0.06))
        colors.append((190, 50, 60))
        opacity.append(1.0)
        # the pendulum: its rod (l_p long) and its bob
        self._l_p = 0.5
        scales += [(0.012, 0.012, self._l_p), (BOB, BOB, BOB)]
        colors += [_ROD, _BOB]
        opacity += [1.0, 1.0]
        last = segments[-1]
        d = last.centre / (float(np.linalg.norm(last.centre)) or 1.0)
        if not np.any(last.centre):
            d = np.array([0.0, 0.0, -1.0])
        self._normal_local = _vec(np.cross(last.axis, d))  # the strike's normal n in the last joint's frame
        self._gap = 0.5 * BOB + last.radius  # the bob's centre from the link's axis at contact [m]
        self._pivot: np.ndarray | None = None  # where the pendulum was let go from (None: it follows the arm)
        self._released: float | None = None
        self._scales = np.array(scales, dtype=np.float32)
        self._base_payload = self._scales[-3].copy()
        self._payload = 0.0
        v, f = _cube()
        k = 4 * n + 3
        self.parts = sc.add_batched_meshes_simple(
            "/arm/parts",
            v,
            f,
            np.tile(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), (k, 1)),
            np.zeros((k, 3), dtype=np.float32),
            batched_scales=self._scales,
            batched_colors=np.array(colors, dtype=np.uint8),
            batched_opacities=np.array(opacity, dtype=np.float32),
            lod="off",
        )
        self._nodes.append(self.parts)
        self._nodes.append(sc.add_label("/arm/labels/pendulum", "pendulum", position=(0.55, -0.1, MOUNT[2] - 0.2)))
        self.pushes = 0
        self.update(np.zeros(n), np.zeros(n), np.zeros(n), 10.0, 0.0)
        client.camera.position = (0.15, -1.3, 0.8)  # across the arm's plane (x, z), a little from above
        client.camera.look_at = (-0.15, 0.0, MOUNT[2] - 0.45)

    def poses(
        self, q: np.ndarray, theta: np.ndarray, q_d: np.ndarray, exaggeration: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Instance orientations (4n + 1, 4) and positions (4n + 1, 3) in the scene (``arm_poses``)."""
        quat, pos = arm_poses(self._plain, q, theta, q_d, exaggeration)
        return quat, pos + MOUNT

    def pendulum(
        self,
        tip_wxyz: np.ndarray,
        tip: np.ndarray,
        t: float,
        t_release: float | None,
        phi0: float,
        phi_now: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The pendulum's rod and bob (orientations (2, 4), positions (2, 3)) in the scene, its pivot
        and angle φ [rad], for the last link's far end at ``tip`` turned by ``tip_wxyz``, at
        simulated time t [s], let go at ``t_release`` [s] (None: held aside) from φ₀ [rad];
        ``phi_now``: its simulated angle (the pendulum a body), else the scripted swing's."""
        R = (float(tip_wxyz[0]), float(tip_wxyz[1]), float(tip_wxyz[2]), float(tip_wxyz[3]))
        n = np.array(_rotate(R, self._normal_local))
        if t_release is None or t_release != self._released:  # held aside, or just let go: from here
            h = -n.copy()
            h[2] = 0.0
            norm = float(np.linalg.norm(h))
            h = h / norm if norm > 0.3 else np.array([1.0, 0.0, 0.0])  # (a link near horizontal: from +x)
            self._pivot = tip + self._gap * h + np.array([0.0, 0.0, self._l_p])
            self._h = h
            self._released = t_release
        assert self._pivot is not None
        phi = pendulum_angle(t, t_release, phi0) if phi_now is None else phi_now
        h = self._h
        down = math.sin(phi) * h - math.cos(phi) * np.array([0.0, 0.0, 1.0])
        axis = np.cross(np.array([0.0, 0.0, -1.0]), h)  # turns −z towards h by φ
        rot = _about(_vec(axis / (float(np.linalg.norm(axis)) or 1.0)), phi)
        wxyz = np.array([rot, rot])
        pos = np.array([self._pivot + 0.5 * self._l_p * down, self._pivot + self._l_p * down])
        return wxyz, pos, self._pivot.copy(), phi

    def update(
        self,
        q: np.ndarray,
        theta: np.ndarray,
        q_d: np.ndarray,
        exaggeration: float,
        payload: float,
        pendulum: tuple[float, float | None, float, float | None] = (0.0, None, 0.6, None),
    ) -> None:
        """Move the arm: angles [rad] per joint, the exaggeration of θ − q, the payload [kg], and the
        pendulum: (t, its release time or None, φ₀, its simulated φ or None) [s, s, rad, rad]."""
        quat, pos = self.poses(np.asarray(q, float), np.asarray(theta, float), np.asarray(q_d, float), exaggeration)
        pq, pp, _pivot, _phi = self.pendulum(quat[-1], pos[-1], *pendulum)
        quat, pos = np.vstack((quat, pq)), np.vstack((pos, pp))
        props: dict = {"batched_wxyzs": quat.astype(np.float32), "batched_positions": pos.astype(np.float32)}
        if payload != self._payload:  # the block's size ∝ ∛mass (a denser look than a fixed block)
            self._payload = payload
            self._scales[-3] = self._base_payload * (1.0 + 1.5 * np.cbrt(max(payload, 0.0)))
            props["batched_scales"] = self._scales.copy()
        push(self.parts, **props)
        self.pushes += 1

    def remove(self) -> None:
        """Take the arm out of the scene."""
        for node in self._nodes:
            node.remove()
        self._nodes.clear()
