"""Read and check a serial-arm URDF before kinematics are built from it.

A malformed file fails here with an error that names the file and the offending element
(``joint[@name='joint3']/limit@upper``), not deep inside the kinematics library.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from octosplat.core.errors import ValidationError

ACTUATED = ("revolute", "continuous", "prismatic")
JOINT_TYPES = ACTUATED + ("fixed", "floating", "planar")


class RobotModelError(ValidationError):
    """A robot description is unreadable or inconsistent; ``field`` is ``<file>: <element>``."""


@dataclass(frozen=True)
class JointSpec:
    """One joint of the chain as the URDF declares it.

    Attributes:
        name: joint name.
        type: URDF joint type.
        parent: parent link name.
        child: child link name.
        lower: lower limit (radians or metres; -inf for continuous joints).
        upper: upper limit (+inf for continuous joints).
        axis: unit joint axis in the child link's frame (x for fixed joints).
        xyz: origin translation, parent to child link at zero motion, metres.
        rpy: origin rotation, roll-pitch-yaw radians (``Rz(yaw) @ Ry(pitch) @ Rx(roll)``).
    """

    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class UrdfChain:
    """The checked text of a URDF and the joints from ``base_link`` to ``flange_link``.

    Attributes:
        path: the file it was read from.
        text: the URDF XML.
        joints: every joint on the chain, base first (fixed ones included).
    """

    path: Path
    text: str
    joints: tuple[JointSpec, ...]

    @property
    def actuated(self) -> tuple[JointSpec, ...]:
        """The moving joints, base first."""
        return tuple(j for j in self.joints if j.type in ACTUATED)


def _floats(path: Path, where: str, text: str | None, n: int, default: str) -> np.ndarray:
    raw = default if text is None else text
    try:
        vals = np.array([float(t) for t in raw.split()], dtype=np.float64)
    except ValueError:
        raise RobotModelError(f"{path}: {where}", raw, f"{n} numbers") from None
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise RobotModelError(f"{path}: {where}", raw, f"{n} finite numbers")
    return vals


def _joint(path: Path, el: ET.Element, links: set[str]) -> JointSpec:
    name = el.get("name")
    if not name:
        raise RobotModelError(f"{path}: joint", "a joint without a name", "joint@name")
    tag = f"joint[@name='{name}']"
    jtype = el.get("type")
    if jtype not in JOINT_TYPES:
        raise RobotModelError(f"{path}: {tag}@type", jtype, f"one of {', '.join(JOINT_TYPES)}")
    ends = {}
    for end in ("parent", "child"):
        sub = el.find(end)
        link = sub.get("link") if sub is not None else None
        if not link:
            raise RobotModelError(f"{path}: {tag}/{end}@link", link, "the name of a link")
        if link not in links:
            raise RobotModelError(f"{path}: {tag}/{end}@link", link, "a link declared in the file")
        ends[end] = link
    origin = el.find("origin")
    xyz = _floats(path, f"{tag}/origin@xyz", None if origin is None else origin.get("xyz"), 3, "0 0 0")
    rpy = _floats(path, f"{tag}/origin@rpy", None if origin is None else origin.get("rpy"), 3, "0 0 0")
    lower, upper = -np.inf, np.inf
    axis = np.array([1.0, 0.0, 0.0])
    if jtype in ACTUATED:
        axis_el = el.find("axis")
        axis = _floats(path, f"{tag}/axis@xyz", None if axis_el is None else axis_el.get("xyz"), 3, "1 0 0")
        if np.linalg.norm(axis) < 1e-9:
            raise RobotModelError(f"{path}: {tag}/axis@xyz", axis.tolist(), "a non-zero axis")
    if jtype in ("revolute", "prismatic"):
        limit = el.find("limit")
        if limit is None:
            raise RobotModelError(f"{path}: {tag}/limit", "missing", f"a <limit> for a {jtype} joint")
        lo = _floats(path, f"{tag}/limit@lower", limit.get("lower"), 1, "0")[0]
        hi = _floats(path, f"{tag}/limit@upper", limit.get("upper"), 1, "0")[0]
        if not lo < hi:
            raise RobotModelError(f"{path}: {tag}/limit", f"lower {lo} >= upper {hi}", "lower < upper")
        lower, upper = float(lo), float(hi)
    unit = tuple(float(a) for a in axis / np.linalg.norm(axis))
    return JointSpec(
        name,
        jtype,
        ends["parent"],
        ends["child"],
        lower,
        upper,
        unit,
        tuple(xyz.tolist()),
        tuple(rpy.tolist()),
    )


def read_urdf(path: str | Path, base_link: str, flange_link: str) -> UrdfChain:
    """Parse ``path`` and return the chain of joints from ``base_link`` to ``flange_link``.

    Raises:
        RobotModelError: naming the file and the element when the file is missing or not XML,
            a joint lacks a valid parent, child, origin, axis or limit, or the two links are not
            joined by a serial chain.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise RobotModelError(f"{path}: (file)", type(e).__name__, "a readable URDF file") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        line, col = e.position
        raise RobotModelError(f"{path}: line {line}, column {col}", str(e), "well-formed XML") from None
    if root.tag != "robot":
        raise RobotModelError(f"{path}: <{root.tag}>", root.tag, "a <robot> root element")
    links = {el.get("name") for el in root.findall("link")} - {None}
    for link in (base_link, flange_link):
        if link not in links:
            raise RobotModelError(f"{path}: link[@name='{link}']", "missing", "a link of that name")
    joints = [_joint(path, el, links) for el in root.findall("joint")]
    by_child = {j.child: j for j in joints}
    chain: list[JointSpec] = []
    link = flange_link
    while link != base_link:
        j = by_child.get(link)
        if j is None or len(chain) > len(joints):
            raise RobotModelError(
                f"{path}: link[@name='{link}']", "no parent joint", f"a serial chain from {base_link!r}"
            )
        chain.append(j)
        link = j.parent
    return UrdfChain(path, text, tuple(reversed(chain)))
