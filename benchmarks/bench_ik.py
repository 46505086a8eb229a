#!/usr/bin/env python
"""IK of a whole writing program: torchcalli.robot against pytorch-kinematics' own IK.

    python benchmarks/bench_ik.py                      # 思 medians, 200 samples per stroke
    python benchmarks/bench_ik.py --result RUN/result.pt   # an optimiser result instead

The strokes are the character's medians resampled by arc length to ``--samples``
points with z = ``--z`` mm (or the optimised trajectory of ``--result``), written
with the default workcell (conf/robot/panda.yaml): dips, transits and all. Both
solvers get every waypoint of the program, seeded from the home configuration.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import platform
import time
from pathlib import Path

import pytorch_kinematics as pk
import torch

from torchcalli.canvas import Canvas
from torchcalli.robot.config import RobotConfig
from torchcalli.robot.ik import orientation_error_deg, plan_joints
from torchcalli.robot.program import build_program
from torchcalli.robot.urdf import load_robot


def resample(points: torch.Tensor, n: int) -> torch.Tensor:
    """(P, 2) polyline -> (n, 2) points evenly spaced by arc length."""
    arc = torch.cat((points.new_zeros(1), (points[1:] - points[:-1]).norm(dim=-1).cumsum(0)))
    s = torch.linspace(0, float(arc[-1]), n, dtype=points.dtype)
    i = torch.searchsorted(arc, s).clamp(1, len(arc) - 1)
    w = ((s - arc[i - 1]) / (arc[i] - arc[i - 1]).clamp_min(1e-12))[:, None]
    return points[i - 1] * (1 - w) + points[i] * w


def strokes_of(args: argparse.Namespace) -> tuple[str, list[torch.Tensor]]:
    if args.result:
        result = torch.load(args.result, map_location="cpu", weights_only=True)
        return str(result.get("char", args.result)), list(result["trajectory"])
    from torchcalli.chars import load_character

    medians = load_character(args.char).medians_mm(Canvas())
    strokes = []
    for m in medians:
        xy = resample(m.to(torch.float64), args.samples)
        strokes.append(torch.cat((xy, torch.full((args.samples, 1), args.z, dtype=xy.dtype)), 1))
    return args.char, strokes


def best_of(repeat: int, fn):
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return min(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--char", default="思")
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--z", type=float, default=3.0, help="press depth of the medians, mm")
    parser.add_argument("--result", type=Path, default=None)
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: torch's)"
    )
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--skip-pk", action="store_true", help="skip pytorch-kinematics' IK")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    cfg = RobotConfig()
    model = load_robot(cfg)
    char, strokes = strokes_of(args)
    start = model.fk(model.home[None])[0, :3, 3]
    program = build_program(strokes, cfg, start_mm=start)
    K = len(program)
    print(
        f"machine: {platform.machine()} {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, "
        f"pytorch-kinematics {importlib.metadata.version('pytorch_kinematics')}"
    )
    print(
        f"program of {char}: {len(strokes)} strokes, {program.n_dips} dips, {K} waypoints, "
        f"{program.duration:.1f} s as planned"
    )

    seconds, traj = best_of(args.repeat, lambda: plan_joints(program, model, cfg.ik))
    step = (traj.q[1:] - traj.q[:-1]).abs().max()
    print(
        f"torchcalli plan_joints (IK + checks + retiming): {seconds:.2f} s "
        f"({1e6 * seconds / K:.0f} us/waypoint), worst position error "
        f"{float(traj.position_error_mm.max()):.2e} mm, orientation "
        f"{float(traj.orientation_error_deg.max()):.2e} deg, largest joint step "
        f"{float(step):.4f} rad"
    )

    if args.skip_pk:
        return
    target = pk.Transform3d(
        pos=program.position / 1000.0,
        rot=program.rotation.expand(K, 3, 3),
        dtype=torch.float64,
    )
    solver = pk.PseudoInverseIK(
        model.chain,
        retry_configs=model.home[None],
        pos_tolerance=cfg.ik.position_tol_mm / 1000.0,
        rot_tolerance=cfg.ik.orientation_tol_rad,
        max_iterations=cfg.ik.max_iterations,
        early_stopping_any_converged=True,
    )
    seconds, sol = best_of(args.repeat, lambda: solver.solve(target))
    q = sol.solutions[:, 0]
    T = model.fk(q)
    pos = (T[:, :3, 3] - program.position).norm(dim=-1)
    rot = orientation_error_deg(T[:, :3, :3], program.rotation)
    step = (q[1:] - q[:-1]).abs().max()
    print(
        f"pytorch-kinematics PseudoInverseIK (one seed: home): {seconds:.2f} s "
        f"({1e6 * seconds / K:.0f} us/waypoint), converged {int(sol.converged.sum())}/{K}, "
        f"worst position error {float(pos.max()):.2e} mm, orientation "
        f"{float(rot.max()):.2e} deg, largest joint step {float(step):.4f} rad"
    )


if __name__ == "__main__":
    main()
