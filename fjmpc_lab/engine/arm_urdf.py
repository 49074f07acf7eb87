"""The chain of an arm's URDF as the lab draws it: per joint its offset from the parent joint,
its axis, and the link it carries (a cylinder: its length, radius and mass).

Read with ``xml.etree`` from the same file Pinocchio builds the dynamics from, so what is
drawn is what is simulated (viser's own URDF support needs yourdfpy and trimesh, which the
lab does not depend on). Only what the shipped arms use is read: revolute joints in a
serial chain, a cylinder visual per link along its own z.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fjmpc_lab.errors import ParameterError


@dataclass(frozen=True)
class Segment:
    """One joint and the link it turns.

    Attributes:
        name: the joint's name in the URDF.
        offset: the joint's origin in its parent link's frame [m] (3,).
        axis: the joint axis in its own frame (3,), unit.
        centre: the link's visual centre in the joint's frame [m] (3,).
        length: the link's visual length along its z [m].
        radius: the link's visual radius [m].
        mass: the link's mass [kg].
    """

    name: str
    offset: np.ndarray
    axis: np.ndarray
    centre: np.ndarray
    length: float
    radius: float
    mass: float

    @property
    def tip(self) -> np.ndarray:
        """The link's far end in the joint's frame [m]: half its length beyond its centre, away
        from the joint (the shipped arms' links point along −z from their joint)."""
        norm = float(np.linalg.norm(self.centre))
        way = self.centre / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
        return self.centre + 0.5 * self.length * way


def _xyz(el: ET.Element | None, attr: str = "xyz") -> np.ndarray:
    if el is None or el.get(attr) is None:
        return np.zeros(3)
    return np.array([float(v) for v in str(el.get(attr)).split()], dtype=float)


def chain(urdf: Path | str) -> tuple[Segment, ...]:
    """The serial chain of revolute joints in ``urdf``, base first.

    Raises:
        ParameterError("urdf", ...): missing, unreadable, or not a serial chain of revolute joints.
    """
    path = Path(urdf)
    if not path.is_file():
        raise ParameterError("urdf", "an existing URDF file", str(path)[-60:])
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ParameterError("urdf", "well-formed XML", str(exc)[:60]) from None
    links = {el.get("name"): el for el in root.findall("link")}
    joints = root.findall("joint")
    by_parent = {}
    for j in joints:
        if j.get("type") != "revolute":
            raise ParameterError("urdf", "revolute joints only", j.get("type"))
        parent = j.find("parent")
        by_parent[None if parent is None else parent.get("link")] = j
    children = {j.find("child").get("link") for j in joints if j.find("child") is not None}  # type: ignore[union-attr]
    bases = [n for n in links if n not in children]
    if len(bases) != 1:
        raise ParameterError("urdf", "one serial chain from one base link", f"{len(bases)} roots")
    out: list[Segment] = []
    link = bases[0]
    while link in by_parent:
        j = by_parent[link]
        child_el = j.find("child")
        child = child_el.get("link") if child_el is not None else None
        body = links.get(child)
        if body is None:
            raise ParameterError("urdf", "a child link for every joint", j.get("name"))
        vis = body.find("visual")
        cyl = vis.find("geometry/cylinder") if vis is not None else None
        centre = _xyz(vis.find("origin") if vis is not None else None)
        length = float(cyl.get("length", 0.0)) if cyl is not None else 0.0
        radius = float(cyl.get("radius", 0.02)) if cyl is not None else 0.02
        mass_el = body.find("inertial/mass")
        mass = float(mass_el.get("value", 0.0)) if mass_el is not None else 0.0
        axis = _xyz(j.find("axis"))
        norm = float(np.linalg.norm(axis))
        axis = axis / norm if norm > 0 else np.array([1.0, 0.0, 0.0])
        out.append(Segment(str(j.get("name")), _xyz(j.find("origin")), axis, centre, length, radius, mass))
        link = child
        if len(out) > len(joints):  # a loop in the file
            raise ParameterError("urdf", "a serial chain without loops", "a loop")
    if len(out) != len(joints):
        raise ParameterError("urdf", "one serial chain of all its joints", f"{len(out)} of {len(joints)}")
    return tuple(out)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about the unit ``axis`` by ``angle`` [rad] (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def frames(segments: tuple[Segment, ...], q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each joint's frame in the base at the angles ``q`` [rad]: (rotation (3, 3), origin [m] (3,)),
    the frame after the joint's own rotation (the link it turns lies in it)."""
    R, p = np.eye(3), np.zeros(3)
    out = []
    for seg, angle in zip(segments, q, strict=True):
        p = p + R @ seg.offset
        R = R @ _rot(seg.axis, float(angle))
        out.append((R, p))
    return out


def tip(segments: tuple[Segment, ...], q: np.ndarray) -> np.ndarray:
    """The last link's far end in the base at ``q`` [rad] [m]."""
    R, p = frames(segments, q)[-1]
    return p + R @ segments[-1].tip
