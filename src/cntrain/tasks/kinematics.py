"""Serial kinematic chains from URDF (paper Sections 4.1 "Forward Kinematics" and 4.2).

:class:`KinematicChain` reads a URDF, checks that the path from the root link to the
end-effector link is a serial chain of revolute/continuous/prismatic/fixed joints, and
gives batched forward kinematics two ways:

* :meth:`KinematicChain.fk` -- hand-written, batched, differentiable (the critics' hot
  path): every joint axis is rotated onto local z once, at load time, and fixed joints
  are folded into the next joint's offset, so a step is two multiply-adds per joint;
* :meth:`KinematicChain.fk_pk` -- the same through pytorch-kinematics (the reference;
  the two agree to 1e-6 m, tested), whose chain also drives the Jacobian IK baseline.

The shipped Sawyer model (``tasks/data/sawyer.urdf``) is :func:`sawyer`; any other serial
chain loads with :meth:`KinematicChain.from_urdf` (``--urdf PATH --ee LINK`` on the CLI).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

__all__ = ["KinematicChain", "SAWYER_EE", "SAWYER_NEUTRAL", "sawyer", "sawyer_urdf_text", "load_chain"]

SAWYER_EE = "right_hand"
# Named pose "neutral" of sawyer_description (right_j0 .. right_j6), radians.
SAWYER_NEUTRAL = (0.00, -1.18, 0.00, 2.18, 0.00, 0.57, 3.3161)
_MOVABLE = ("revolute", "continuous", "prismatic")


def _floats(text: str | None, n: int, what: str, default: tuple[float, ...]) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise ValueError(f"{what} must hold {n} numbers, got {text!r}")
    return vals


def _rpy(r: float, p: float, y: float) -> Tensor:
    """URDF fixed-axis roll-pitch-yaw: ``Rz(y) @ Ry(p) @ Rx(r)`` ``[3, 3]`` (float64)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return torch.tensor([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                         [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                         [-sp, cp * sr, cp * cr]], dtype=torch.float64)


def _z_to(axis: Tensor) -> Tensor:
    """A rotation ``[3, 3]`` taking local z onto the unit vector ``axis``."""
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    k = torch.linalg.cross(z, axis)
    s, c = float(k.norm()), float(axis @ z)
    if s < 1e-12:
        return torch.eye(3, dtype=torch.float64) if c > 0 else torch.diag(torch.tensor([1.0, -1.0, -1.0],
                                                                                        dtype=torch.float64))
    k = k / s
    kx = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=torch.float64)
    angle = math.atan2(s, c)
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _homogeneous(rot: Tensor, xyz: tuple[float, ...]) -> Tensor:
    t = torch.eye(4, dtype=torch.float64)
    t[:3, :3], t[:3, 3] = rot, torch.tensor(xyz, dtype=torch.float64)
    return t


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str
    parent: str
    child: str
    origin: Tensor  # [4, 4]
    axis: Tensor  # [3], unit
    lower: float
    upper: float


def _parse(text: str, source: str) -> tuple[dict[str, _Joint], set[str]]:
    """Joints keyed by child link, and all link names; errors name the file and the fix."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"URDF {source} is not valid XML ({exc}); pass a well-formed URDF with "
                         "--urdf") from None
    if root.tag != "robot":
        raise ValueError(f"URDF {source} has root element <{root.tag}>, expected <robot>")
    links = {e.get("name", "") for e in root.findall("link")}
    by_child: dict[str, _Joint] = {}
    for e in root.findall("joint"):
        name, kind = e.get("name", "?"), e.get("type", "")
        parent, child = e.find("parent"), e.find("child")
        if parent is None or child is None:
            raise ValueError(f"URDF {source}: joint {name!r} lacks a <parent> or <child> element")
        p, c = parent.get("link", ""), child.get("link", "")
        for link in (p, c):
            if link not in links:
                raise ValueError(f"URDF {source}: joint {name!r} refers to link {link!r}, which is not "
                                 "defined")
        if c in by_child:
            raise ValueError(f"URDF {source}: link {c!r} has two parent joints ({by_child[c].name!r} and "
                             f"{name!r}), so the model is not a serial chain / tree; remove one")
        o = e.find("origin")
        xyz = _floats(o.get("xyz") if o is not None else None, 3, f"joint {name!r} origin xyz", (0.0,) * 3)
        rpy = _floats(o.get("rpy") if o is not None else None, 3, f"joint {name!r} origin rpy", (0.0,) * 3)
        ax = e.find("axis")
        axis = torch.tensor(_floats(ax.get("xyz") if ax is not None else None, 3, f"joint {name!r} axis",
                                    (1.0, 0.0, 0.0)), dtype=torch.float64)
        lower, upper = -math.pi, math.pi
        if kind in ("revolute", "prismatic"):
            lim = e.find("limit")
            if lim is None or lim.get("lower") is None or lim.get("upper") is None:
                raise ValueError(f"URDF {source}: {kind} joint {name!r} needs <limit lower=.. upper=..>")
            lower, upper = float(lim.get("lower", "")), float(lim.get("upper", ""))
            if not lower < upper:
                raise ValueError(f"URDF {source}: joint {name!r} has lower limit {lower} >= upper {upper}")
        if kind in _MOVABLE and float(axis.norm()) < 1e-12:
            raise ValueError(f"URDF {source}: joint {name!r} has a zero axis")
        unit = axis / max(float(axis.norm()), 1e-12)
        by_child[c] = _Joint(name, kind, p, c, _homogeneous(_rpy(*rpy), xyz), unit, lower, upper)
    return by_child, links


class KinematicChain:
    """The serial chain from the URDF's root link to link ``ee``.

    Args:
        urdf_text: the URDF document (kept, so checkpoints can rebuild the chain).
        ee: end-effector link name.
        source: where the text came from (used in error messages).
        neutral: a named rest pose ``[D]`` (default: the middle of the joint limits).
    """

    def __init__(self, urdf_text: str, ee: str, source: str = "<urdf text>",
                 neutral: tuple[float, ...] | None = None) -> None:
        by_child, links = _parse(urdf_text, source)
        if ee not in links:
            shown = ", ".join(sorted(links)[:12]) + (" ..." if len(links) > 12 else "")
            raise ValueError(f"URDF {source} has no link {ee!r}; choose --ee from its links: {shown}")
        path: list[_Joint] = []
        link, seen = ee, {ee}
        while link in by_child:
            joint = by_child[link]
            if joint.kind not in (*_MOVABLE, "fixed"):
                raise ValueError(f"URDF {source}: joint {joint.name!r} is of type {joint.kind!r}; a serial "
                                 "chain takes revolute, continuous, prismatic or fixed joints")
            if joint.parent in seen:
                raise ValueError(f"URDF {source}: the joints above link {ee!r} form a loop, not a serial "
                                 "chain")
            path.append(joint)
            link = joint.parent
            seen.add(link)
        path.reverse()
        movable = [j for j in path if j.kind in _MOVABLE]
        if not movable:
            raise ValueError(f"URDF {source}: no movable joint between the root link {link!r} and {ee!r}")
        self.urdf_text, self.ee, self.source, self.root = urdf_text, ee, source, link
        self.joint_names = [j.name for j in movable]
        self.prismatic = [j.kind == "prismatic" for j in movable]
        self.lower = torch.tensor([j.lower for j in movable], dtype=torch.float64)  # [D]
        self.upper = torch.tensor([j.upper for j in movable], dtype=torch.float64)  # [D]
        mid = tuple(float(v) for v in (self.lower + self.upper) / 2)
        self.neutral = torch.tensor(mid if neutral is None else neutral, dtype=torch.float64)
        if self.neutral.shape != (self.dof,):
            raise ValueError(f"neutral pose needs {self.dof} values, got {len(self.neutral)}")
        # Fold fixed joints and axis alignments: offsets[0] @ M(q0) @ offsets[1] @ ... @ offsets[D],
        # M(q) a rotation about (or translation along) local z.
        offsets, t = [], torch.eye(4, dtype=torch.float64)
        for j in path:
            t = t @ j.origin
            if j.kind in _MOVABLE:
                align = _homogeneous(_z_to(j.axis), (0.0, 0.0, 0.0))
                offsets.append(t @ align)
                t = align.T.clone()
        offsets.append(t)
        self._offsets = torch.stack(offsets)  # [D + 1, 4, 4]
        self._cache: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor]] = {}
        self._pk: dict[torch.dtype, Any] = {}

    @classmethod
    def from_urdf(cls, path: str | Path, ee: str) -> KinematicChain:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"URDF file {str(p)!r} does not exist; pass an existing file with --urdf")
        try:
            text = p.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"URDF file {str(p)!r} is not a text (UTF-8) file ({exc.reason} at byte "
                             f"{exc.start}); pass a URDF (XML) file with --urdf") from None
        return cls(text, ee, source=repr(str(p)))

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def _consts(self, like: Tensor) -> tuple[Tensor, Tensor]:
        key = (like.dtype, like.device)
        if key not in self._cache:
            off = self._offsets.to(dtype=like.dtype, device=like.device)
            self._cache[key] = (off[:, :3, :3].contiguous(), off[:, :3, 3].contiguous())
        return self._cache[key]

    def fk(self, q: Tensor) -> Tensor:
        """End-effector position in the root frame, hand-written: ``q: [..., D] -> [..., 3]``
        (differentiable; metres for the shipped Sawyer)."""
        if q.shape[-1] != self.dof:
            raise ValueError(f"joint angles must have {self.dof} values in the last dimension, got "
                             f"{tuple(q.shape)}")
        rots, trans = self._consts(q)
        shape, qf = q.shape[:-1], q.reshape(-1, self.dof)
        r = rots[0].expand(qf.shape[0], 3, 3)  # frame of joint 0: [B, 3, 3] (columns = axes)
        p = trans[0].expand(qf.shape[0], 3)
        for i in range(self.dof):
            qi = qf[:, i : i + 1]
            if self.prismatic[i]:
                p = p + r[:, :, 2] * qi
            else:  # rotate the x and y columns about z
                c, s = torch.cos(qi), torch.sin(qi)
                x, y = r[:, :, 0], r[:, :, 1]
                r = torch.stack([x * c + y * s, y * c - x * s, r[:, :, 2]], dim=2)
            p = p + r @ trans[i + 1]
            if i + 1 < self.dof:
                r = r @ rots[i + 1]
        return p.reshape(*shape, 3)

    def pk_chain(self, dtype: torch.dtype = torch.float32) -> Any:
        """The pytorch-kinematics ``SerialChain`` root -> ee (built once per dtype)."""
        if dtype not in self._pk:
            import pytorch_kinematics as pk

            try:
                chain = pk.build_serial_chain_from_urdf(self.urdf_text.encode(), self.ee)
            except Exception as exc:  # its URDF parser is stricter (e.g. <limit> needs effort, velocity)
                raise ValueError(f"pytorch-kinematics cannot read URDF {self.source}: {exc}") from exc
            chain = chain.to(dtype=dtype)
            # continuous joints come with infinite limits, on which its IK's limit enforcement
            # (wrap to the middle of the limits) returns NaN: give them this chain's [-pi, pi]
            chain.low = self.lower.to(dtype)
            chain.high = self.upper.to(dtype)
            self._pk[dtype] = chain
        return self._pk[dtype]

    def fk_pk(self, q: Tensor) -> Tensor:
        """End-effector position through pytorch-kinematics: ``q: [B, D] -> [B, 3]``."""
        m: Tensor = self.pk_chain(q.dtype).forward_kinematics(q).get_matrix()
        return m[:, :3, 3]

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> Tensor:
        """Joint configurations uniform within the limits: ``[n, D]``."""
        u = torch.rand(n, self.dof, generator=generator, dtype=torch.float64)
        return (self.lower + u * (self.upper - self.lower)).to(dtype)

    def to_dict(self) -> dict[str, Any]:
        """What rebuilds the chain (stored in checkpoints): URDF text, ee link, neutral pose."""
        return {"urdf_text": self.urdf_text, "ee": self.ee, "source": self.source,
                "neutral": self.neutral.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KinematicChain:
        return cls(d["urdf_text"], d["ee"], d.get("source", "<checkpoint>"), tuple(d["neutral"]))


def sawyer_urdf_text() -> str:
    """The shipped kinematics-only Sawyer URDF (package data)."""
    return resources.files("cntrain.tasks").joinpath("data/sawyer.urdf").read_text()


def sawyer() -> KinematicChain:
    """Rethink Sawyer, base -> right_hand, 7 revolute joints, neutral pose of sawyer_description."""
    return KinematicChain(sawyer_urdf_text(), SAWYER_EE, "sawyer.urdf (shipped)", SAWYER_NEUTRAL)


def load_chain(urdf: str | Path | None, ee: str | None) -> KinematicChain:
    """``--urdf PATH --ee LINK`` -> chain; no ``urdf`` = the shipped Sawyer."""
    if urdf is None:
        if ee not in (None, SAWYER_EE):
            return KinematicChain(sawyer_urdf_text(), str(ee), "sawyer.urdf (shipped)")
        return sawyer()
    if ee is None:
        raise ValueError("--urdf needs --ee LINK (the end-effector link of that chain)")
    return KinematicChain.from_urdf(urdf, ee)
