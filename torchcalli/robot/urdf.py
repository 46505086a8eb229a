"""The robot model: a URDF loaded with pytorch-kinematics, plus the brush as a fixed tool.

The default URDF is the Franka Panda shipped with the pybullet wheel
(``pybullet_data/franka_panda/panda.urdf``, Apache-2.0, with its meshes); any other
URDF (e.g. franka_description's) is chosen by ``RobotConfig.urdf``. The brush is a
fixed joint ``brush.length_mm`` along the end-effector link's z axis, so the chain's
end frame is the brush tip. pytorch-kinematics works in metres; this module's
public API speaks millimetres.
"""

from __future__ import annotations

import contextlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import RobotConfig

if TYPE_CHECKING:  # imported where a chain is built: it takes a second (it loads matplotlib)
    import pytorch_kinematics as pk

__all__ = ["TIP_LINK", "LinkMesh", "RobotModel", "default_urdf", "load_robot", "rpy_to_matrix"]

#: Name of the link added at the brush tip.
TIP_LINK = "torchcalli_brush_tip"
MESH_KINDS = ("visual", "collision")


def default_urdf() -> Path:
    """The Franka Panda URDF of the pybullet wheel."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def rpy_to_matrix(rpy: Tensor) -> Tensor:
    """URDF roll-pitch-yaw (fixed axes x, y, z) to a rotation, R = Rz(y) Ry(p) Rx(r).

    Args:
        rpy: (..., 3) rad.
    Returns:
        (..., 3, 3).
    """
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    rows = (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


@dataclass(frozen=True, eq=False)
class LinkMesh:
    """One mesh of a link, for drawing.

    Attributes:
        link: the URDF link it belongs to.
        path: the mesh file (checked to exist).
        scale: (3,) mesh scale from the URDF.
        origin: (4, 4) pose of the mesh in the link frame, metres (URDF units).
    """

    link: str
    path: Path
    scale: tuple[float, float, float]
    origin: Tensor


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A serial arm from its base link to the brush tip. J joints.

    Attributes:
        urdf: the URDF file.
        chain: pytorch-kinematics serial chain, base link -> brush tip, metres, float64.
        full_chain: every link of the URDF and the brush (fingers included), for drawing.
        joint_names: the J actuated joints of ``chain``, in order.
        ee_link: the link holding the brush.
        lower, upper: (J,) rad position limits.
        velocity_limit: (J,) rad/s.
        home: (J,) rad home configuration (inside the limits).
        tool: (4, 4) brush tip in the ``ee_link`` frame, mm.
        meshes: the link meshes (visual or collision, as configured).
        grip_mm: opening of each gripper finger when drawn (the brush handle's radius).
    """

    urdf: Path
    chain: pk.SerialChain
    full_chain: pk.Chain
    joint_names: tuple[str, ...]
    ee_link: str
    lower: Tensor
    upper: Tensor
    velocity_limit: Tensor
    home: Tensor
    tool: Tensor
    meshes: tuple[LinkMesh, ...]
    grip_mm: float = 0.0

    @property
    def n_joints(self) -> int:
        """J."""
        return len(self.joint_names)

    def fk(self, q: Tensor) -> Tensor:
        """Brush-tip pose in the base frame.

        Args:
            q: (K, J) rad.
        Returns:
            (K, 4, 4) homogeneous transforms, translation in mm.
        """
        T = self.chain.forward_kinematics(q.to(torch.float64)).get_matrix().clone()
        T[:, :3, 3] *= 1000.0
        return T

    def link_poses(self, q: Tensor) -> dict[str, Tensor]:
        """Pose of every link of the URDF, for drawing; fingers open by ``grip_mm``.

        Args:
            q: (P, J) rad.
        Returns:
            link name -> (P, 4, 4) in the base frame, metres.
        """
        q = q.to(torch.float64)
        joints = self.full_chain.get_joints()
        th = torch.zeros(q.shape[0], len(joints), dtype=torch.float64)
        for j, joint in enumerate(joints):
            if joint.name in self.joint_names:
                th[:, j] = q[:, self.joint_names.index(joint.name)]
            elif joint.joint_type == "prismatic":
                low, high = joint.limits if joint.limits is not None else (0.0, math.inf)
                th[:, j] = min(max(self.grip_mm / 1000.0, low), high)
        poses = self.full_chain.forward_kinematics(th)
        return {name: tf.get_matrix() for name, tf in poses.items()}


@contextlib.contextmanager
def _quiet_urdf_parser() -> Iterator[None]:
    """pytorch-kinematics' URDF parser prints every tag it ignores (its documented hook)."""
    from pytorch_kinematics.urdf_parser_py import xml_reflection
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core

    saved = core.on_error, xml_reflection.on_error
    core.on_error = xml_reflection.on_error = lambda message: None
    try:
        yield
    finally:
        core.on_error, xml_reflection.on_error = saved


def _floats(text: str | None, n: int, default: float = 0.0) -> list[float]:
    if text is None:
        return [default] * n
    values = [float(v) for v in text.split()]
    if len(values) != n:
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return values


def _origin(element: ET.Element | None) -> Tensor:
    """(4, 4) from a URDF <origin xyz rpy> (identity when absent)."""
    T = torch.eye(4, dtype=torch.float64)
    if element is not None:
        xyz = _floats(element.get("xyz"), 3)
        rpy = _floats(element.get("rpy"), 3)
        T[:3, :3] = rpy_to_matrix(torch.tensor(rpy, dtype=torch.float64))
        T[:3, 3] = torch.tensor(xyz, dtype=torch.float64)
    return T


def _resolve_mesh(filename: str, urdf_dir: Path) -> Path:
    """A URDF mesh reference (``package://pkg/...``, ``file://...`` or relative) as a file.

    ``package://`` is searched in the URDF's folder and its parents, with and
    without the package name, so both pybullet's ``package://meshes/...`` and a
    ROS package's ``package://franka_description/meshes/...`` resolve.
    """
    if filename.startswith("file://"):
        candidates = [Path(filename[len("file://") :])]
    elif filename.startswith("package://"):
        rest = Path(filename[len("package://") :])
        parts = rest.parts
        candidates = []
        for folder in (urdf_dir, *urdf_dir.parents[:3]):
            candidates.append(folder / rest)
            if len(parts) > 1:
                candidates.append(folder / Path(*parts[1:]))
    else:
        candidates = [urdf_dir / filename]
    for path in candidates:
        if path.is_file():
            return path
    raise TorchcalliError(
        f"mesh {filename!r} of the URDF not found (looked for {candidates[0]}); "
        f"install it beside the URDF or set robot.urdf to a complete robot description"
    )


def _link_meshes(root: ET.Element, urdf_dir: Path, kind: str) -> tuple[LinkMesh, ...]:
    meshes = []
    for link in root.findall("link"):
        for element in link.findall(kind):
            mesh = element.find("geometry/mesh")
            if mesh is None or not mesh.get("filename"):
                continue
            scale = tuple(_floats(mesh.get("scale"), 3, default=1.0))
            path = _resolve_mesh(mesh.get("filename"), urdf_dir)
            meshes.append(LinkMesh(link.get("name"), path, scale, _origin(element.find("origin"))))
    return tuple(meshes)


def _joint_limits(joint: ET.Element) -> tuple[float, float, float]:
    """(lower, upper, velocity): safety_controller soft limits where present, else <limit>."""
    limit = joint.find("limit")
    attrs = limit.attrib if limit is not None else {}
    lower, upper = float(attrs.get("lower", "-inf")), float(attrs.get("upper", "inf"))
    if joint.get("type") == "continuous":
        lower, upper = -math.inf, math.inf
    safety = joint.find("safety_controller")
    if safety is not None:
        lower = float(safety.get("soft_lower_limit", lower))
        upper = float(safety.get("soft_upper_limit", upper))
    return lower, upper, float(attrs.get("velocity", "inf"))


def _vector(name: str, values: list[float] | None, n: int, fallback: list[float]) -> Tensor:
    if values is None:
        return torch.tensor(fallback, dtype=torch.float64)
    values = [float(v) for v in values]
    if len(values) != n:
        raise TorchcalliError(f"robot.{name} needs {n} values (one per joint), got {len(values)}")
    return torch.tensor(values, dtype=torch.float64)


def load_robot(cfg: RobotConfig) -> RobotModel:
    """Load the URDF, add the brush and read limits, home and meshes.

    Args:
        cfg: the workcell; uses ``urdf``, ``ee_link``, ``brush.length_mm``, the
            limits, ``home_rad`` and ``export.meshes``.
    Returns:
        The :class:`RobotModel`. A missing URDF or mesh, an unknown link, a home
        outside the limits: :class:`TorchcalliError`.
    """
    path = Path(cfg.urdf).expanduser() if cfg.urdf else default_urdf()
    if not path.is_file():
        raise TorchcalliError(f"robot URDF not found: {path}; set robot.urdf to a URDF file")
    if cfg.export.meshes not in MESH_KINDS:
        raise TorchcalliError(
            f"robot.export.meshes must be one of {MESH_KINDS}, got {cfg.export.meshes!r}"
        )
    length = float(cfg.brush.length_mm)
    if not math.isfinite(length) or length < 0:
        raise TorchcalliError(f"robot.brush.length_mm must be >= 0 mm, got {length}")
    try:
        root = ET.parse(path).getroot()
        links = [link.get("name") for link in root.findall("link")]
        if cfg.ee_link not in links:
            raise TorchcalliError(
                f"robot.ee_link {cfg.ee_link!r} is not a link of {path}; links: {', '.join(links)}"
            )
        joints = {joint.get("name"): joint for joint in root.findall("joint")}
        meshes = _link_meshes(root, path.parent, cfg.export.meshes)

        # the brush: a fixed tool along the end-effector link's z axis
        ET.SubElement(root, "link", name=TIP_LINK)
        tool_joint = ET.SubElement(root, "joint", name=f"{TIP_LINK}_joint", type="fixed")
        ET.SubElement(tool_joint, "parent", link=cfg.ee_link)
        ET.SubElement(tool_joint, "child", link=TIP_LINK)
        ET.SubElement(tool_joint, "origin", xyz=f"0 0 {length / 1000.0!r}", rpy="0 0 0")
        data = ET.tostring(root, encoding="unicode")
        import pytorch_kinematics as pk

        with _quiet_urdf_parser():
            chain = pk.build_serial_chain_from_urdf(data, TIP_LINK).to(dtype=torch.float64)
            full_chain = pk.build_chain_from_urdf(data).to(dtype=torch.float64)
        names = tuple(chain.get_joint_parameter_names())
        limits = [_joint_limits(joints[name]) for name in names]
    except (ET.ParseError, ValueError, KeyError, AttributeError) as exc:
        if isinstance(exc, TorchcalliError):
            raise
        raise TorchcalliError(f"cannot read the URDF {path}: {exc}") from None
    n = len(names)
    if n == 0:
        raise TorchcalliError(f"no actuated joint between the base of {path} and {cfg.ee_link!r}")
    lower = _vector("joint_lower_rad", cfg.joint_lower_rad, n, [lim[0] for lim in limits])
    upper = _vector("joint_upper_rad", cfg.joint_upper_rad, n, [lim[1] for lim in limits])
    velocity = _vector("velocity_limit_rad_s", cfg.velocity_limit_rad_s, n, [v[2] for v in limits])
    home = _vector("home_rad", cfg.home_rad, n, [0.0] * n)
    if not bool((lower < upper).all()):
        raise TorchcalliError("robot joint limits: every lower limit must be below its upper one")
    if not bool((velocity > 0).all()):
        raise TorchcalliError("robot.velocity_limit_rad_s must be > 0 rad/s for every joint")
    outside = ((home < lower) | (home > upper)).nonzero().flatten().tolist()
    if outside:
        j = outside[0]
        raise TorchcalliError(
            f"robot.home_rad: {names[j]} = {home[j]:.4f} rad is outside "
            f"[{lower[j]:.4f}, {upper[j]:.4f}]; choose a home inside the joint limits"
        )
    tool = torch.eye(4, dtype=torch.float64)
    tool[2, 3] = length
    return RobotModel(
        urdf=path,
        chain=chain,
        full_chain=full_chain,
        joint_names=names,
        ee_link=cfg.ee_link,
        lower=lower,
        upper=upper,
        velocity_limit=velocity,
        home=home,
        tool=tool,
        meshes=meshes,
        grip_mm=float(cfg.brush.radius_mm),
    )
