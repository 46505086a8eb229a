"""Robot outputs of a character: joint trajectory (CSV, JSON), program tensors, 3-D scene,
and the 1 kHz stream a Panda plays (CSV, ``.npz``, ROS 2 ``JointTrajectory`` YAML).

Everything is computed first and then written file by file through
:mod:`torchcalli.io`, so a failure (out of reach, a missing mesh) leaves no file
and each file is whole.
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
import trimesh
from torch import Tensor

from torchcalli.errors import TorchcalliError, first_line
from torchcalli.io import atomic_write_bytes, atomic_write_text
from torchcalli.robot.collision import check_transits
from torchcalli.robot.config import RobotConfig, as_robot_config
from torchcalli.robot.ik import JointTrajectory, one_thread, plan_joints, trajectory_report
from torchcalli.robot.program import (
    SEGMENTS,
    WRITE,
    Program,
    build_program,
    paper_pose,
    paper_to_base,
)
from torchcalli.robot.stream import (
    JointStream,
    check_path,
    check_stream,
    stream_limits,
    stroke_times,
    time_stream,
)
from torchcalli.robot.urdf import RobotModel, load_robot
from torchcalli.schedule import Schedule

__all__ = [
    "FILES",
    "format_summary",
    "joint_csv",
    "joint_json",
    "load_joint_trajectory",
    "plan_character",
    "plan_stream",
    "program_npz",
    "ros_trajectory_yaml",
    "scene_glb",
    "stream_csv",
    "stream_npz",
    "write_robot_outputs",
]

#: The files written into the output folder.
FILES = (
    "joint_trajectory.csv",
    "joint_trajectory.json",
    "program.npz",
    "scene.glb",
    "stream.csv",
    "stream.npz",
    "joint_trajectory_ros.yaml",
)
#: glTF is y-up; the robot base is z-up: x -> x, y -> -z, z -> y.
Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
ROBOT_RGBA = (235, 235, 235, 255)
PAPER_RGBA = (250, 248, 240, 255)
STONE_RGBA = (45, 45, 50, 255)
BRUSH_RGBA = (150, 100, 60, 255)
HAIR_RGBA = (20, 20, 20, 255)


def _plan(
    trajectory: list[Tensor] | Tensor, cfg: RobotConfig, schedule: Schedule | None
) -> tuple[RobotModel, Program, JointTrajectory, dict]:
    """The model, the program at its planned times, the IK and its summary."""
    model = load_robot(cfg)
    home_tip = model.fk(model.home[None])[0, :3, 3]
    program = build_program(trajectory, cfg, start_mm=home_tip, schedule=schedule)
    traj = plan_joints(program, model, cfg.ik)
    retimed = traj.program
    write_steps = (retimed.segment[1:] == WRITE).nonzero().flatten() + 1
    summary = {
        "strokes": int(retimed.stroke.max()) + 1,
        "dips": retimed.n_dips,
        "write_time_s": float((retimed.t[write_steps] - retimed.t[write_steps - 1]).sum()),
        **trajectory_report(traj, model),
    }
    return model, program, traj, summary


def plan_character(
    trajectory: list[Tensor] | Tensor, cfg: RobotConfig, schedule: Schedule | None = None
) -> tuple[RobotModel, JointTrajectory, dict]:
    """Program, IK and checks for one character's strokes.

    Args:
        trajectory: S tensors (M_s, 3) mm (or one (S, M, 3) tensor), paper frame.
        cfg: the workcell.
        schedule: dips and writing speed (None: dip before every stroke, 20 mm/s).
    Returns:
        The robot model, the retimed :class:`JointTrajectory` and a summary dict.
    """
    model, _, traj, summary = _plan(trajectory, cfg, schedule)
    return model, traj, summary


def plan_stream(
    program: Program, q: Tensor, model: RobotModel, cfg: RobotConfig
) -> tuple[JointStream, dict]:
    """The 1 kHz stream of a planned program and its checks (:mod:`torchcalli.robot.stream`).

    Args:
        program: the program at its planned times.
        q: (K, J) rad, its IK solution.
        model: the robot.
        cfg: the workcell (``stream``, the acceleration and jerk limits).
    Returns:
        The stream and its summary: the largest fraction of each limit per joint,
        the tip's largest distance from the path while writing, the transits'
        clearance, the strokes written slower than the schedule, the seconds taken.
    Raises:
        TorchcalliError: a sample over a limit, off the path or too close to
            something, in one line.
    """
    start = time.perf_counter()
    with one_thread():  # small tensors: a second thread only waits (see ik.one_thread)
        stream = time_stream(program, q.numpy(), model, cfg)
        lim = stream_limits(model, cfg)
        fractions = check_stream(stream, lim, float(cfg.stream.limit_fraction))
        path_mm = check_path(stream, program, model, float(cfg.stream.path_tolerance_mm))
        clearance = check_transits(stream, model, cfg)
    t_plan = program.t.numpy()
    slower, off = [], 0.0
    writes = [(a, b, s) for a, b, seg, s in program.runs() if seg == WRITE]
    for (a, b, s), timed in zip(writes, stroke_times(stream, program), strict=True):
        planned = t_plan[a - 1 : b] - t_plan[a - 1]  # the schedule's times (Result.times)
        off = max(off, float(np.abs(timed - planned).max()))
        took, due = float(timed[-1]), float(planned[-1])
        if took > 1.02 * due + 0.05:
            slower.append({"stroke": s, "planned_s": due, "timed_s": took})
    names = list(stream.joint_names)
    summary = {
        "samples": len(stream.t),
        "rate_hz": stream.rate_hz,
        "duration_s": stream.duration,
        "write_time_s": float((stream.segment == WRITE).sum() / stream.rate_hz),
        "limit_fraction": float(cfg.stream.limit_fraction),
        "peak_fraction": {k: dict(zip(names, v, strict=True)) for k, v in fractions.items()},
        "max_fraction": {k: max(v) for k, v in fractions.items()},
        "max_path_error_mm": path_mm,
        **clearance,
        "strokes_slower_than_schedule": slower,
        "max_time_off_schedule_s": off,
        "planning_s": time.perf_counter() - start,
    }
    return stream, summary


def joint_csv(traj: JointTrajectory) -> str:
    """``t,q1,...,qJ`` in seconds and radians, one row per waypoint."""
    n = traj.q.shape[1]
    lines = [",".join(["t"] + [f"q{j + 1}" for j in range(n)])]
    for t, q in zip(traj.t.tolist(), traj.q.tolist(), strict=True):
        lines.append(",".join(f"{v:.9g}" for v in [t, *q]))
    return "\n".join(lines) + "\n"


def joint_json(traj: JointTrajectory, summary: Mapping) -> str:
    """The joint trajectory with its labels and the summary, as JSON."""
    program = traj.program
    data = {
        "units": {"t": "s", "q": "rad", "velocity": "rad/s"},
        "joint_names": list(traj.joint_names),
        "t": traj.t.tolist(),
        "q": traj.q.tolist(),
        "segment": [SEGMENTS[i] for i in program.segment.tolist()],
        "stroke": program.stroke.tolist(),
        "summary": dict(summary),
    }
    return json.dumps(data, indent=1)


def program_npz(traj: JointTrajectory, model: RobotModel, cfg: RobotConfig) -> bytes:
    """Cartesian and joint tensors of the program as an ``.npz`` archive."""
    program = traj.program
    arrays = {
        "t": program.t,  # (K,) s
        "position_base_mm": program.position,  # (K, 3)
        "position_paper_mm": program.position_paper,  # (K, 3)
        "rotation_base": program.rotation,  # (3, 3)
        "segment": program.segment,  # (K,) index into segment_names
        "stroke": program.stroke,  # (K,)
        "q": traj.q,  # (K, J) rad
        "velocity": traj.velocity,  # (K, J) rad/s
        "position_error_mm": traj.position_error_mm,
        "orientation_error_deg": traj.orientation_error_deg,
        "time_scale": traj.time_scale,
        "joint_lower": model.lower,
        "joint_upper": model.upper,
        "velocity_limit": model.velocity_limit,
        "paper_pose_mm": paper_pose(cfg.paper),  # (4, 4) paper frame in the base frame
    }
    arrays = {k: v.detach().cpu().numpy() for k, v in arrays.items()}
    arrays["segment_names"] = np.array(SEGMENTS)
    arrays["joint_names"] = np.array(traj.joint_names)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def stream_csv(stream: JointStream) -> str:
    """``t,q1..qJ,dq1..dqJ`` in s, rad and rad/s, one row per sample."""
    n = stream.q.shape[1]
    header = ",".join(["t"] + [f"q{j + 1}" for j in range(n)] + [f"dq{j + 1}" for j in range(n)])
    table = np.column_stack((stream.t, stream.q, stream.dq))
    buffer = io.StringIO()
    np.savetxt(buffer, table, fmt=["%.3f"] + ["%.10f"] * n + ["%.8f"] * n, delimiter=",")
    return header + "\n" + buffer.getvalue()


def stream_npz(stream: JointStream, model: RobotModel, cfg: RobotConfig) -> bytes:
    """The stream's arrays, labels and limits as an ``.npz`` archive."""
    lim = stream_limits(model, cfg)
    arrays = {
        "t": stream.t,  # (M,) s
        "q": stream.q,  # (M, J) rad
        "dq": stream.dq,  # (M, J) rad/s
        "ddq": stream.ddq,  # (M, J) rad/s^2
        "segment": stream.segment,  # (M,) index into segment_names
        "stroke": stream.stroke,  # (M,)
        "waypoint": stream.waypoint,  # (M,) fractional program waypoint, NaN in transits
        "knot": stream.knot,  # (M,) the samples in the ROS trajectory
        "rate_hz": np.float64(stream.rate_hz),
        "joint_lower": lim.lower,
        "joint_upper": lim.upper,
        "velocity_limit": lim.velocity,
        "acceleration_limit": lim.acceleration,
        "jerk_limit": lim.jerk,
        "segment_names": np.array(SEGMENTS),
        "joint_names": np.array(stream.joint_names),
    }
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def ros_trajectory_yaml(stream: JointStream) -> str:
    """A ROS 2 ``trajectory_msgs/msg/JointTrajectory`` of the stream's knots (each program
    waypoint, and every ``stream.knot_step_s`` in transits and dwells) with positions,
    velocities and accelerations, so a joint trajectory controller interpolates quintics."""
    lines = ["header:", "  frame_id: ''", "joint_names: [" + ", ".join(stream.joint_names) + "]"]
    lines.append("points:")
    for k in np.flatnonzero(stream.knot).tolist():
        ns = round(float(stream.t[k]) * 1e9)
        lines += [
            "- positions: [" + ", ".join(f"{v:.10f}" for v in stream.q[k]) + "]",
            "  velocities: [" + ", ".join(f"{v:.8f}" for v in stream.dq[k]) + "]",
            "  accelerations: [" + ", ".join(f"{v:.6f}" for v in stream.ddq[k]) + "]",
            f"  time_from_start: {{sec: {ns // 10**9}, nanosec: {ns % 10**9}}}",
        ]
    return "\n".join(lines) + "\n"


def _mesh(path: Path, scale: tuple[float, float, float], plain: bool) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for a corrupt file
        raise TorchcalliError(f"cannot read the mesh {path}: {exc}") from None
    mesh.apply_scale(scale)
    if (
        plain
        or not isinstance(mesh.visual, trimesh.visual.TextureVisuals)
        or (getattr(mesh.visual.material, "image", None) is None)
    ):
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=ROBOT_RGBA)
    return mesh


def _solid(mesh: trimesh.Trimesh, rgba: tuple[int, int, int, int]) -> trimesh.Trimesh:
    mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=rgba)
    return mesh


def _polylines(lines: list[np.ndarray]) -> trimesh.path.Path3D:
    """One Path3D of several (n_i, 3) polylines."""
    starts = np.cumsum([0] + [len(line) for line in lines])
    entities = [
        trimesh.path.entities.Line(np.arange(a, b))
        for a, b in zip(starts[:-1], starts[1:], strict=True)
    ]
    return trimesh.path.Path3D(entities=entities, vertices=np.concatenate(lines))


def _scene_poses(traj: JointTrajectory, n: int) -> list[int]:
    """The start, then poses spread over the writing waypoints."""
    writing = (traj.program.segment == WRITE).nonzero().flatten()
    if n <= 1 or writing.numel() == 0:
        return [0]
    pick = torch.linspace(0, writing.numel() - 1, n - 1).round().long()
    return [0] + writing[pick].tolist()


def scene_glb(traj: JointTrajectory, model: RobotModel, cfg: RobotConfig) -> bytes:
    """A glTF scene (metres, y up): the robot at a few poses, paper, ink stone, brush path.

    Args:
        traj: the planned trajectory; the robot is drawn by forward kinematics of it.
        model: the robot (its link meshes).
        cfg: the workcell (paper, ink stone, brush, ``export.scene_poses``).
    Returns:
        The ``.glb`` file's bytes.
    """
    scene = trimesh.Scene()
    pose = paper_pose(cfg.paper).numpy()

    def add(geometry, name: str, transform: np.ndarray, geom_name: str | None = None) -> None:
        scene.add_geometry(
            geometry, node_name=name, geom_name=geom_name or name, transform=Y_UP @ transform
        )

    def in_paper(transform_mm: np.ndarray) -> np.ndarray:
        T = pose @ transform_mm
        T[:3, 3] /= 1000.0
        return T

    # robot at a few poses: each link mesh stored once, placed at every pose
    plain = cfg.export.meshes == "collision"
    meshes = [(m, _mesh(m.path, m.scale, plain)) for m in model.meshes]
    picks = _scene_poses(traj, int(cfg.export.scene_poses))
    links = model.link_poses(traj.q[picks])
    tips = model.fk(traj.q[picks]).numpy()
    b = cfg.brush
    hair = _solid(trimesh.creation.cone(b.radius_mm / 1000.0, b.hair_length_mm / 1000.0), HAIR_RGBA)
    handle_mm = b.length_mm - b.hair_length_mm
    handle = None
    if handle_mm > 0:
        handle = _solid(
            trimesh.creation.cylinder(b.radius_mm / 1000.0, handle_mm / 1000.0), BRUSH_RGBA
        )
    for p in range(len(picks)):
        for i, (link_mesh, mesh) in enumerate(meshes):
            T = links[link_mesh.link][p].numpy() @ link_mesh.origin.numpy()
            add(mesh, f"pose{p}_{link_mesh.link}_{i}", T, geom_name=f"{link_mesh.link}_{i}")
        tip = tips[p].copy()
        tip[:3, 3] /= 1000.0
        shift = np.eye(4)
        shift[2, 3] = -b.hair_length_mm / 1000.0  # cone base up the brush, apex at the tip
        add(hair, f"pose{p}_brush_hair", tip @ shift, geom_name="brush_hair")
        if handle is not None:
            shift[2, 3] = -(b.length_mm + b.hair_length_mm) / 2000.0
            add(handle, f"pose{p}_brush_handle", tip @ shift, geom_name="brush_handle")

    # the paper sheet (its top face on the paper plane) and the character box
    side = cfg.paper.size_mm + 2 * cfg.paper.margin_mm
    sheet = _solid(trimesh.creation.box((side / 1000.0, side / 1000.0, 0.0005)), PAPER_RGBA)
    centre = np.eye(4)
    centre[:3, 3] = (cfg.paper.size_mm / 2, cfg.paper.size_mm / 2, 0.25)
    add(sheet, "paper", in_paper(centre))
    s = cfg.paper.size_mm
    box = torch.tensor([[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0], [0, 0, 0]], dtype=torch.float64)
    outline = paper_to_base(box, torch.from_numpy(pose)).numpy() / 1000.0
    add(_polylines([outline]), "character_box", np.eye(4))

    # the ink stone: a cylinder from its ink surface down to the paper plane (paper z > 0)
    stone = cfg.ink_stone
    top = float(stone.surface_z_mm)
    height = max(-top, 1.0)
    radius = stone.radius_mm / 1000.0
    cylinder = _solid(trimesh.creation.cylinder(radius, height / 1000.0), STONE_RGBA)
    centre = np.eye(4)
    centre[:3, 3] = (stone.center_mm[0], stone.center_mm[1], top + height / 2)
    add(cylinder, "ink_stone", in_paper(centre))

    # the brush-tip path: the whole program, and the written strokes on their own
    program = traj.program
    path_m = program.position.numpy() / 1000.0
    add(_polylines([path_m]), "brush_path", np.eye(4))
    # a stroke starts on the approach's last waypoint (its first sample)
    strokes = [path_m[a - 1 : b] for a, b, seg, _ in program.runs() if seg == WRITE]
    if strokes:
        add(_polylines(strokes), "written_strokes", np.eye(4))
    return scene.export(file_type="glb")


def load_joint_trajectory(path: str | Path, joint_names: tuple[str, ...]) -> JointTrajectory:
    """Read back the joint trajectory of a ``program.npz`` written by :func:`program_npz`.

    Args:
        path: the ``program.npz`` file (``<run_dir>/robot/program.npz``).
        joint_names: the model's J joint names.
    Returns:
        The :class:`JointTrajectory`, float64 tensors.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {  # the numbers; the names are text
                k: torch.from_numpy(data[k].copy())
                for k in data.files
                if data[k].dtype.kind in "fiub"
            }
    except FileNotFoundError:
        raise TorchcalliError(f"robot program {path} does not exist") from None
    except Exception as exc:  # a damaged archive: zipfile, pickle or value errors
        # numpy's advice for pickled data (load it unsafely) is wrong for a user's file
        why = "not an .npz archive of arrays" if "pickle" in str(exc) else first_line(exc)
        raise TorchcalliError(f"cannot read the robot program {path}: {why}") from None
    need = {"t", "position_base_mm", "position_paper_mm", "rotation_base", "segment", "stroke"}
    need |= {"q", "velocity", "position_error_mm", "orientation_error_deg", "time_scale"}
    missing = sorted(need - set(arrays))
    if missing:
        raise TorchcalliError(f"{path} is not a torchcalli robot program (missing {missing})")
    if arrays["q"].shape[1] != len(joint_names):
        raise TorchcalliError(
            f"{path} has {arrays['q'].shape[1]} joints but the robot model {len(joint_names)}"
        )
    program = Program(
        t=arrays["t"],
        position=arrays["position_base_mm"],
        position_paper=arrays["position_paper_mm"],
        rotation=arrays["rotation_base"],
        segment=arrays["segment"].long(),
        stroke=arrays["stroke"].long(),
    )
    return JointTrajectory(
        program=program,
        q=arrays["q"],
        velocity=arrays["velocity"],
        position_error_mm=arrays["position_error_mm"],
        orientation_error_deg=arrays["orientation_error_deg"],
        time_scale=arrays["time_scale"],
        joint_names=tuple(joint_names),
    )


def write_robot_outputs(
    trajectory: list[Tensor] | Tensor,
    cfg: RobotConfig | Mapping,
    out_dir: str | Path,
    schedule: Schedule | None = None,
) -> dict:
    """Plan the robot's writing of a character and write its files.

    Writes into ``out_dir``: ``joint_trajectory.csv`` (header ``t,q1,...,q7``,
    seconds and radians, the IK waypoints), ``joint_trajectory.json``,
    ``program.npz``, the 1 kHz stream ``stream.csv`` (``t,q1..q7,dq1..dq7``) and
    ``stream.npz``, ``joint_trajectory_ros.yaml`` and, unless ``cfg.export.scene``
    is false, ``scene.glb``. A stream over a limit, off the path or too close to
    the table, the stone or the arm writes nothing.

    Args:
        trajectory: S tensors (M_s, 3) mm in the paper frame (or one (S, M, 3)
            tensor), the optimised strokes.
        cfg: a :class:`RobotConfig` or its Hydra node (``cfg.robot``).
        out_dir: the folder for the files (``<run_dir>/robot``).
        schedule: dips and writing speed, the result's (``Result.schedule``).
    Returns:
        The summary: waypoints, duration, dips, IK errors, limit margins, files.
    """
    cfg = as_robot_config(cfg)
    out_dir = Path(out_dir)
    model, program, traj, summary = _plan(trajectory, cfg, schedule)
    stream, summary["stream"] = plan_stream(program, traj.q, model, cfg)
    contents: dict[str, str | bytes] = {
        "joint_trajectory.csv": joint_csv(traj),
        "program.npz": program_npz(traj, model, cfg),
        "stream.csv": stream_csv(stream),
        "stream.npz": stream_npz(stream, model, cfg),
        "joint_trajectory_ros.yaml": ros_trajectory_yaml(stream),
    }
    if cfg.export.scene:
        contents["scene.glb"] = scene_glb(traj, model, cfg)
    names = [name for name in FILES if name in contents or name.endswith(".json")]
    summary["files"] = [str(out_dir / name) for name in names]
    contents["joint_trajectory.json"] = joint_json(traj, summary)
    for name, data in contents.items():
        if isinstance(data, str):
            atomic_write_text(out_dir / name, data)
        else:
            atomic_write_bytes(out_dir / name, data)
    return summary


def format_summary(summary: Mapping, title: str = "robot") -> str:
    """A few lines for the terminal from the summary of :func:`write_robot_outputs`."""
    margin = summary["joint_limit_margin_rad"]
    speed = summary["peak_velocity_fraction"]
    tight, fast = min(margin, key=margin.get), max(speed, key=speed.get)
    slowed = ", ".join(
        f"{s['segment']} of stroke {s['stroke']} x{s['factor']:.2f}"
        for s in summary["slowed_segments"]
    )
    lines = [
        f"{title}: {summary['strokes']} strokes, {summary['dips']} dips, "
        f"{summary['waypoints']} waypoints, {summary['duration_s']:.1f} s "
        f"(writing {summary['write_time_s']:.1f} s)",
        f"  IK: worst position error {summary['max_position_error_mm']:.2g} mm, "
        f"orientation {summary['max_orientation_error_deg']:.2g} deg",
        f"  joints: closest to a limit {margin[tight]:.3f} rad ({tight}), peak speed "
        f"{100 * speed[fast]:.0f}% of the limit ({fast}), "
        f"largest step {summary['max_joint_step_rad']:.4f} rad",
        f"  slowed to the velocity limits: {slowed or 'nothing'}",
    ]
    if "stream" in summary:
        st = summary["stream"]
        peak = ", ".join(f"{k} {v:.2f}" for k, v in st["max_fraction"].items())
        late = ", ".join(str(s["stroke"] + 1) for s in st["strokes_slower_than_schedule"])
        lines += [
            f"  1 kHz stream: {st['duration_s']:.1f} s (writing {st['write_time_s']:.1f} s), "
            f"peak fraction of the limits: {peak}; tip off the path <= "
            f"{st['max_path_error_mm']:.3f} mm; planned and checked in {st['planning_s']:.1f} s",
            f"  strokes slower than the schedule: {late or 'none'}",
        ]
    lines += [f"  wrote {path}" for path in summary.get("files", [])]
    return "\n".join(lines)
