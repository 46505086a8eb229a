"""Transits clear of the table, the ink stone and the arm itself.

The stream's transits are joint-space moves (:mod:`torchcalli.robot.stream`), so
the brush and the links leave the Cartesian lines of the program. The links are
the URDF's collision meshes in pybullet (DIRECT mode); the table is a slab whose
top is the paper plane, the ink stone a cylinder from the paper to its ink
surface; the brush by its tip, its lowest point as it hangs down. A sample is checked
whenever any point of the arm may have moved ``stream.clearance_mm`` since the
last check (joint steps times the arm's reach), and every checked sample must
keep that clearance: so no sample in between touches anything.
"""

from __future__ import annotations

import numpy as np

from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import RobotConfig
from torchcalli.robot.program import TRANSIT, paper_pose
from torchcalli.robot.stream import JointStream
from torchcalli.robot.urdf import RobotModel

__all__ = ["REACH_M", "check_transits", "checked_samples"]

#: Farthest any point of a Panda with a 0.2 m brush lies from a joint axis, m (reach
#: 0.855 m plus the brush): a joint step of dq moves no point more than REACH_M dq.
REACH_M = 1.1
#: Half-thickness of the table slab under the paper, m.
TABLE_HALF_M = 0.05


def checked_samples(
    q: np.ndarray,  # (m, J) rad
    step_mm: float,  # mm
) -> np.ndarray:
    """Indices of the samples (m, J) rad to check so that between two of them no point of
    the arm moves more than ``step_mm`` (the first and last always)."""
    moved = np.concatenate(([0.0], np.cumsum(np.abs(np.diff(q, axis=0)).sum(-1)))) * REACH_M * 1e3
    keep = np.flatnonzero(np.diff(np.floor(moved / step_mm), prepend=-1.0) > 0)
    return np.unique(np.concatenate((keep, [0, len(q) - 1])))


def _quaternion(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()  # x, y, z, w as pybullet


def check_transits(stream: JointStream, model: RobotModel, cfg: RobotConfig) -> dict:
    """Refuse a transit sample closer than ``stream.clearance_mm`` to the table, the ink
    stone or another link of the arm.

    Args:
        stream: the 1 kHz stream; its transit samples are checked.
        model: the robot (URDF, joint names, brush).
        cfg: the workcell (paper pose, ink stone, clearance).
    Returns:
        {"checked_samples": n, "min_brush_clearance_mm": the brush tip's least height
        over the table or the stone}.
    Raises:
        TorchcalliError: the first sample too close, naming the time, the link and
            what it would hit.
    """
    import pybullet as p

    rows = np.flatnonzero(stream.segment == TRANSIT)
    if rows.size == 0:
        return {"checked_samples": 0, "min_brush_clearance_mm": None}
    clearance = float(cfg.stream.clearance_mm)
    picks = rows[checked_samples(stream.q[rows], clearance)]
    pose = paper_pose(cfg.paper).numpy()
    R, origin = pose[:3, :3], pose[:3, 3] / 1000.0
    stone = cfg.ink_stone
    height = max(-float(stone.surface_z_mm), 1.0) / 1000.0
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(model.urdf), useFixedBase=True, physicsClientId=cid)
        index, links = {}, {-1: "base"}
        for i in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, i, physicsClientId=cid)
            index[info[1].decode()], links[i] = i, info[12].decode()
        index_of_link = {name: i for i, name in links.items()}
        arm = [index[name] for name in model.joint_names]
        for i in range(p.getNumJoints(body, physicsClientId=cid)):
            if (
                i not in arm
                and p.getJointInfo(body, i, physicsClientId=cid)[2] == p.JOINT_PRISMATIC
            ):
                p.resetJointState(body, i, model.grip_mm / 1000.0, physicsClientId=cid)

        def place(shape: int, centre_paper_m: np.ndarray) -> int:
            return p.createMultiBody(
                0,
                shape,
                basePosition=(origin + R @ centre_paper_m).tolist(),
                baseOrientation=_quaternion(R),
                physicsClientId=cid,
            )

        size = float(cfg.paper.size_mm) / 1000.0
        table = place(
            p.createCollisionShape(
                p.GEOM_BOX, halfExtents=[2.0, 2.0, TABLE_HALF_M], physicsClientId=cid
            ),
            np.array([size / 2, size / 2, TABLE_HALF_M]),
        )
        centre = np.array([*stone.center_mm, 0.0]) / 1000.0
        centre[2] = -height / 2  # paper z < 0: above the paper
        ink = place(
            p.createCollisionShape(
                p.GEOM_CYLINDER, radius=stone.radius_mm / 1000.0, height=height, physicsClientId=cid
            ),
            centre,
        )

        def pose_at(q: np.ndarray) -> None:
            values = [[v] for v in q.tolist()]
            p.resetJointStatesMultiDof(body, arm, values, physicsClientId=cid)

        # link pairs: not parent and child, and apart at home (touching meshes are one part)
        shaped = [i for i in links if p.getCollisionShapeData(body, i, physicsClientId=cid)]
        pose_at(model.home.numpy())
        pairs = [
            (a, b)
            for a in shaped
            for b in shaped
            if a < b
            and p.getJointInfo(body, b, physicsClientId=cid)[16] != a
            and not p.getClosestPoints(body, body, 0.0, a, b, physicsClientId=cid)
        ]
        slot = {i: n for n, i in enumerate(shaped)}
        pa = np.array([slot[a] for a, _ in pairs], dtype=np.int64)
        pb = np.array([slot[b] for _, b in pairs], dtype=np.int64)
        hand = index_of_link[model.ee_link]
        d = clearance / 1000.0
        nearest = np.inf
        for k in picks.tolist():
            pose_at(stream.q[k])
            hits = [
                (pt, "the table")
                for pt in p.getClosestPoints(body, table, d, physicsClientId=cid)
                if pt[3] != -1  # the base stands on the table
            ]
            hits += [
                (pt, "the ink stone")
                for pt in p.getClosestPoints(body, ink, d, physicsClientId=cid)
            ]
            # the exact distance only for links whose bounding boxes come within d
            box = np.array([p.getAABB(body, i, physicsClientId=cid) for i in shaped])
            lo, hi = box[:, 0], box[:, 1]
            near = ~((lo[pa] - d > hi[pb]) | (lo[pb] - d > hi[pa])).any(-1)
            for a, b in np.asarray(pairs)[near].tolist():
                hits += [
                    (pt, f"the arm's {links[b]}")
                    for pt in p.getClosestPoints(body, body, d, a, b, physicsClientId=cid)
                ]
            if hits:
                pt, what = min(hits, key=lambda h: h[0][8])
                fix = (
                    "move the paper (robot.paper.xyz_mm) or the posture (robot.home_rad)"
                    if what.startswith("the arm's")
                    else "raise robot.motion.safe_height_mm or move the ink stone"
                )
                raise TorchcalliError(
                    f"robot stream: the transit at t = {stream.t[k]:.3f} s brings "
                    f"{links[pt[3]]} {max(pt[8], 0.0) * 1e3:.1f} mm from {what}, under "
                    f"robot.stream.clearance_mm = {clearance:g}; {fix}"
                )
            # the brush: its tip above the table and, over the stone, above the ink
            flange, turn = p.getLinkState(body, hand, physicsClientId=cid)[4:6]
            axis = np.array(p.getMatrixFromQuaternion(turn)).reshape(3, 3)[:, 2]
            tip = np.array(flange) + axis * model.tool[2, 3].item() / 1000.0
            tip_paper = R.T @ (tip - origin) * 1000.0
            over_stone = np.hypot(*(tip_paper[:2] - np.asarray(stone.center_mm))) < (
                stone.radius_mm + clearance
            )
            top = float(stone.surface_z_mm) if over_stone else 0.0
            gap = top - tip_paper[2]
            nearest = min(nearest, gap)
            if gap < clearance:
                what = "the ink stone" if over_stone else "the table"
                raise TorchcalliError(
                    f"robot stream: the transit at t = {stream.t[k]:.3f} s brings the brush tip "
                    f"{max(gap, 0.0):.1f} mm from {what}, under robot.stream.clearance_mm = "
                    f"{clearance:g}; raise robot.motion.safe_height_mm"
                )
    finally:
        p.disconnect(physicsClientId=cid)
    return {"checked_samples": int(picks.size), "min_brush_clearance_mm": float(nearest)}
