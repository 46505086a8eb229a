"""The writing twin: a run's writing program executed in a stand-in world, and its scan.

The world differs from the optimiser's model only through the effects that are
switched on, each one module with its parameters in ``conf/twin/``:

    joint trajectory --arm--> executed brush tip (believed paper frame)
        --placement--> tip on the true paper --contact--> the point's path
        --brush (bristles or the model's), ink--> ink and dwell per stroke
        --paper--> the page --scan--> the image

Every effect off (preset ``ideal``), the twin writes what ``torchcalli.simulate``
paints for the same trajectory. The schedule of the run (when the brush is
dipped) is the one the optimiser assumed; the ink reservoir refills at each dip.
Randomness (hair scatter, ink clumps, paper grain, sensor noise) comes from one
seed, split into one stream per effect, so the same seed gives the same scan bit
for bit and switching one effect on leaves the others' draws as they were.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchcalli.checks import as_config, check_ranges
from torchcalli.errors import TorchcalliError
from torchcalli.robot.program import APPROACH, DIP, LIFT, WRITE, check_on_sheet, paper_pose
from torchcalli.twin import arm, bristles, contact, ink, marks, paper, placement, scan
from torchcalli.twin.raster import Raster, StrokePath

__all__ = ["EFFECTS", "TwinConfig", "TwinScan", "as_twin_config", "stroke_paths", "write_twin"]

#: The effects, in the order the world applies them.
EFFECTS = ("arm", "placement", "contact", "bristles", "ink", "paper", "scan")
#: Independent random streams, one per consumer, spawned from the seed in this order.
_STREAMS = ("bristles", "ink", "paper", "scan", "captures", "contact")


@dataclass
class TwinConfig:
    """The stand-in world (``twin=PRESET``, ``conf/twin/<preset>.yaml``).

    Attributes:
        name: the preset's name, recorded in ``truth.json``.
        supersample: the world paints on a raster this many times finer than the scan.
        arm, placement, contact, bristles, ink, paper, scan: the effects, each with
            ``enabled`` and its parameters (see their modules).
    """

    name: str = "ideal"
    supersample: int = 2
    arm: arm.ArmConfig = field(default_factory=arm.ArmConfig)
    placement: placement.PlacementConfig = field(default_factory=placement.PlacementConfig)
    contact: contact.ContactConfig = field(default_factory=contact.ContactConfig)
    bristles: bristles.BristlesConfig = field(default_factory=bristles.BristlesConfig)
    ink: ink.InkConfig = field(default_factory=ink.InkConfig)
    paper: paper.SheetConfig = field(default_factory=paper.SheetConfig)
    scan: scan.ScanConfig = field(default_factory=scan.ScanConfig)

    def check(self, size_mm: float | None = None) -> None:
        """Every setting of the world, before any work; ``size_mm``, the run's box,
        where known (it bounds the scan's shift)."""
        check_ranges("twin", self, {"supersample": (1, 8, True, True)}, integers=("supersample",))
        self.arm.check()
        self.placement.check()
        self.contact.check()
        self.bristles.check()
        self.ink.check()
        self.paper.check()
        self.scan.check(size_mm)

    @property
    def enabled(self) -> list[str]:
        """The effects switched on, in the world's order."""
        return [name for name in EFFECTS if getattr(self, name).enabled]


def as_twin_config(cfg: Any = None) -> TwinConfig:
    """A :class:`TwinConfig` from None (``ideal``), itself, a dict or a Hydra node."""
    return as_config(TwinConfig, cfg, "twin config")


@dataclass(frozen=True, eq=False)
class TwinScan:
    """What the twin's scanner saw.

    Attributes:
        observed: (P, P) uint8 scan of the page, white paper and dark ink, the
            character box's framing (misregistered by the ``scan`` effect).
        captures: (S, P, P) uint8, the camera's view of the page after each stroke.
        page: (P, P) float ink on the page in [0, 1], before the scanner.
        truth: plain JSON: preset, seed, every effect's parameters, what the
            scanner applied, the arm's tracking.
        timings: seconds per stage (``arm``, ``brush`` with the ink, ``paper``, ``scan``).
    """

    observed: Tensor
    captures: Tensor
    page: Tensor
    truth: dict
    timings: dict


def stroke_paths(
    t: np.ndarray, points: np.ndarray, segment: np.ndarray, stroke: np.ndarray, dipped
) -> list[StrokePath]:
    """Cut a program's executed tip path into the strokes' paths on the paper.

    Args:
        t: (K,) s; points: (K, 3) mm, tip on the true paper; segment, stroke: (K,)
            the program's labels; dipped: S flags of the schedule.
    Returns:
        S paths: each stroke's descent, writing and lift, from the waypoint above
        its first sample.
    """
    paths = []
    for s, was_dipped in enumerate(dipped):
        idx = np.flatnonzero((stroke == s) & np.isin(segment, (APPROACH, WRITE, LIFT)))
        if len(idx) == 0:
            raise TorchcalliError(f"the robot program has no writing for stroke {s + 1}")
        idx = np.concatenate(([max(idx[0] - 1, 0)], idx))
        paths.append(StrokePath(s, t[idx], points[idx], bool(was_dipped)))
    return paths


def _program_dips(program) -> list[int]:
    return sorted({s for _, _, seg, s in program.runs() if seg == DIP})


def write_twin(result, cfg: TwinConfig | None = None, app=None, plan=None, seed: int = 0):
    """Write a run's character in the twin world and scan it.

    Args:
        result: the run's :class:`~torchcalli.optimize.Result` (its trajectory and
            schedule).
        cfg: the world (None: ``ideal``, every effect off).
        app: the run's :class:`~torchcalli.config.AppConfig` (brush, canvas, splat,
            robot); None: the defaults.
        plan: ``(RobotModel, JointTrajectory)`` of the run's robot program; None:
            planned here with the project's robot module.
        seed: the world's randomness.
    Returns:
        :class:`TwinScan`.
    """
    from torchcalli.config import to_app_config
    from torchcalli.robot.export import plan_character
    from torchcalli.simulate import as_brush

    cfg = as_twin_config(cfg)
    app = to_app_config(app)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise TorchcalliError(f"seed must be a whole number >= 0, got {seed!r}")
    cfg.check(float(app.canvas.size_mm))
    check_on_sheet(result.trajectory, app.robot.paper)  # before minutes of planning
    schedule = result.schedule
    timings = dict.fromkeys(("plan", "arm", "brush", "paper", "scan"), 0.0)
    t0 = time.perf_counter()
    if plan is None:
        model, joints, _ = plan_character(list(result.trajectory.cpu()), app.robot, schedule)
    else:
        model, joints = plan
    program = joints.program
    if _program_dips(program) != [s for s, d in enumerate(schedule.dipped) if d]:
        raise TorchcalliError(
            f"the robot program dips before strokes {[s + 1 for s in _program_dips(program)]} "
            "but the result's schedule does not: rerun scripts/robot.py on this run directory"
        )
    timings["plan"] = time.perf_counter() - t0

    truth: dict = {"preset": cfg.name, "seed": seed, "enabled": cfg.enabled}
    truth["effects"] = {name: asdict(getattr(cfg, name)) for name in EFFECTS}
    truth["schedule"] = schedule.to_dict()
    t0 = time.perf_counter()
    tip = program.position_paper.numpy().astype(np.float64)
    t_tip = program.t.numpy()
    if cfg.arm.enabled:
        pose = paper_pose(app.robot.paper)
        if cfg.arm.stream:  # the 1 kHz stream a Panda is sent, its tip mapped to the waypoints
            from torchcalli.robot.stream import time_stream

            stream = time_stream(program, joints.q.numpy(), model, app.robot)
            run = arm.execute(arm.stream_plan(stream, model, pose), model, pose, cfg.arm)
            t_tip, tip = arm.at_waypoints(run, stream, program)  # the brush sees its timing
            writing = stream.segment == WRITE
        else:
            run = arm.execute(joints, model, pose, cfg.arm)
            tip = run.tip_paper
            writing = program.segment.numpy() == WRITE
        truth["arm"] = {
            "stream": bool(cfg.arm.stream),
            "real_time_factor": run.real_time_factor,
            "sim_time_s": run.sim_time_s,
            "mean_tracking_error_mm": float(run.tracking_error_mm.mean()),
            "max_tracking_error_mm": float(run.tracking_error_mm.max()),
            "writing_mean_tracking_error_mm": float(run.tracking_error_mm[writing].mean()),
            "writing_max_tracking_error_mm": float(run.tracking_error_mm[writing].max()),
        }
    timings["arm"] = time.perf_counter() - t0

    size_mm = float(app.canvas.size_mm)
    raster = Raster(
        size_mm=size_mm, pixels=int(app.canvas.eval_pixels), supersample=cfg.supersample
    )
    true_tip = placement.to_true_paper(tip, cfg.placement, size_mm)
    paths = stroke_paths(
        t_tip,
        true_tip,
        program.segment.numpy(),
        program.stroke.numpy(),
        schedule.dipped,
    )
    streams = dict(zip(_STREAMS, np.random.SeedSequence(seed).spawn(len(_STREAMS)), strict=True))
    rng = {k: np.random.default_rng(v) for k, v in streams.items()}
    paths = contact.apply(paths, cfg.contact, rng["contact"])
    brush = as_brush(app.brush)
    if cfg.bristles.enabled:  # the brush's load shared by its hairs, by the band each sweeps
        hairs = int(cfg.bristles.hairs)
        share = 2.0 * cfg.bristles.contact_radius_mm / ink.TYPICAL_WIDTH_MM
        reservoir = ink.Reservoir(cfg.ink, n=hairs, share=share)
    else:
        reservoir = ink.Reservoir(cfg.ink)
    page = raster.zeros()
    # one sheet: its fibre grain is the same under every stroke
    grain = paper.grain_texture(raster, cfg.paper, rng["paper"]) if cfg.paper.enabled else None
    captures, state = [], None
    for path in paths:
        t0 = time.perf_counter()
        if path.dipped:
            reservoir.refill()
        if cfg.bristles.enabled:
            laid, dwell, state = bristles.paint(
                path, raster, reservoir, rng["bristles"], cfg.bristles, state
            )
        else:
            laid, dwell, state = marks.paint(
                path, raster, brush, reservoir, rng["ink"], state, app.splat
            )
        t1 = time.perf_counter()
        laid = paper.apply(laid, dwell, raster, cfg.paper, rng["paper"], texture=grain)
        page = 1.0 - (1.0 - page) * (1.0 - laid)  # layers of ink on the sheet
        t2 = time.perf_counter()
        captures.append(scan.apply(raster.downsample(page), size_mm, cfg.scan, rng["captures"])[0])
        timings["brush"] += t1 - t0
        timings["paper"] += t2 - t1
        timings["scan"] += time.perf_counter() - t2
    t0 = time.perf_counter()
    final = raster.downsample(page)
    observed, scanned = scan.apply(final, size_mm, cfg.scan, rng["scan"])
    timings["scan"] += time.perf_counter() - t0
    truth["scan_applied"] = scanned
    truth["ink_mm2"] = float((final > 0.5).sum() * (size_mm / raster.pixels) ** 2)
    return TwinScan(
        observed=torch.from_numpy(observed),
        captures=torch.from_numpy(np.stack(captures)),
        page=torch.from_numpy(final),
        truth=truth,
        timings=timings,
    )
