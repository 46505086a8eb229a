"""The job of each entry point: its schema, its YAML in ``conf/`` and how it is read.

``scripts/<name>.py`` composes ``conf/<yaml>.yaml`` against its schema in :data:`JOBS`;
:func:`store_configs` stores every schema in Hydra's ConfigStore and
:func:`read_job` turns a composed config into its dataclass and checks it.
Relative paths in a job are taken from the directory the command runs in.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf

from torchcalli.brush import BRUSHES, brush_config
from torchcalli.checks import as_config, check_ranges
from torchcalli.config import AppConfig, CanvasConfig, SolveConfig
from torchcalli.data.build import RayConfig
from torchcalli.errors import TorchcalliError
from torchcalli.render import SplatConfig
from torchcalli.robot.config import RobotConfig
from torchcalli.schedule import ScheduleConfig
from torchcalli.sim2real.fit import DiagnoseConfig
from torchcalli.sim2real.validate import ValidateConfig
from torchcalli.twin import TwinConfig

__all__ = [
    "JOBS",
    "AppConfig",
    "CalibrateConfig",
    "DatasetJobConfig",
    "DiagnoseJobConfig",
    "Job",
    "RobotJobConfig",
    "SimulateConfig",
    "TwinJobConfig",
    "ValidateJobConfig",
    "read_job",
    "store_configs",
]


@dataclass
class SimulateConfig:
    """``scripts/simulate.py`` (``conf/simulate.yaml``): a trajectory file drawn into a PNG.

    Relative paths are taken from the directory the command runs in.
    """

    # JSON {"strokes": [[[x, y, z], ...], ...]} (mm) or .pt: (S, M, 3) or a list of (M_s, 3)
    trajectory: str = MISSING
    out: str = MISSING  # PNG written: white paper, dark ink, all strokes composited
    device: str = "cpu"  # cpu, cuda, cuda:N or auto
    # the file's schedule wins (a run's trajectory.json or result.pt has one) unless
    # schedule.* is given on the command line
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    canvas: CanvasConfig = field(default_factory=CanvasConfig)  # canvas.pixels=512 to evaluate
    splat: SplatConfig = field(default_factory=SplatConfig)
    brush: Any = MISSING  # the brush group: brush=dynamic or brush=simple

    def check(self) -> None:
        """Every numeric setting, before the trajectory is read."""
        self.schedule.check()
        self.canvas.check()
        self.splat.check()
        brush_config(self.brush).check()


@dataclass
class CalibrateConfig:
    """``scripts/calibrate.py`` (``conf/calibrate.yaml``): a brush fitted to measured marks.

    Relative paths are taken from the directory the command runs in.
    """

    measurements: str = MISSING  # table: z (m), width, drag, offset (mm); '#' lines skipped
    out: str = "conf/brush/calibrated.yaml"  # brush config written for brush=calibrated

    def check(self) -> None:
        if not str(self.out).endswith((".yaml", ".yml")):
            raise TorchcalliError(f"out must be a .yaml file (a brush config), got {self.out!r}")


@dataclass
class RobotJobConfig:
    """``scripts/robot.py`` (``conf/robot_job.yaml``): a run directory and the workcell."""

    run_dir: str = MISSING  # the run directory of scripts/optimize.py
    robot: RobotConfig = field(default_factory=RobotConfig)  # the robot group

    def check(self) -> None:
        self.robot.check()


@dataclass
class TwinJobConfig:
    """``scripts/write_twin.py`` (``conf/write_twin.yaml``): a run, a world (``twin``), a seed."""

    run_dir: str = MISSING
    seed: int = 0
    twin: TwinConfig = field(default_factory=TwinConfig)

    def check(self) -> None:
        check_ranges("", self, {"seed": (0, 2**32 - 1, True, True)}, integers=("seed",))
        self.twin.check()


@dataclass
class DiagnoseJobConfig:
    """``scripts/diagnose.py`` (``conf/diagnose.yaml``): what to diagnose and how."""

    run_dir: str | None = None
    observed: Any = None  # a path, or a list of paths of one trajectory's scans
    rescans: Any = None  # [[A, B], ...]: pairs of scans of one sheet
    scans: str | None = None
    fit: bool = True  # diagnose each scan of the scans= form, not only decompose
    out_dir: str | None = None
    char: str | None = None
    simulated: str | None = None
    effects: str | None = None  # an effects.yaml to apply unchanged (given_effects)
    tensorboard: bool = True
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)

    def check(self) -> None:
        self.diagnose.check()


@dataclass
class ValidateJobConfig:
    """``scripts/validate_sim2real.py`` (``conf/validate.yaml``): the blind validation."""

    validate: ValidateConfig = field(default_factory=ValidateConfig)
    trials: int | None = None  # shorthands for validate.trials, .seed, .source
    seed: int | None = None
    source: str | None = None
    out: str | None = None

    def check(self) -> None:
        for key in ("trials", "seed", "source"):
            if getattr(self, key) is not None:
                setattr(self.validate, key, getattr(self, key))
        self.validate.check()


@dataclass
class DatasetJobConfig(SolveConfig):
    """``scripts/dataset.py`` (``conf/dataset.yaml``): the solve settings of every
    character, and where and what to write."""

    out: str = MISSING
    chars: str = "embedded"  # all, embedded, a string of characters, or a file of them
    batch_size: int = 4  # characters per task (one LM batch on one device)
    shard_size: int = 256  # characters per shard, rounded to whole batches
    progress: bool = True  # a progress bar with the rate and the time left, on stderr
    ray: RayConfig = field(default_factory=RayConfig)

    def check(self) -> None:
        """The solve's settings and this job's, before any work."""
        super().check()
        check_ranges(
            "",
            self,
            {"batch_size": (1, 1024, True, True), "shard_size": (1, 1_000_000, True, True)},
            integers=("batch_size", "shard_size"),
        )
        check_ranges(
            "ray",
            self.ray,
            {"num_cpus": (1, 100_000, True, True), "gpus_per_task": (0.0, 64.0, True, True)},
            integers=("num_cpus",),
            optional=("num_cpus", "gpus_per_task"),
        )

    def app(self) -> AppConfig:
        """The main job's settings each character is solved with (no TensorBoard)."""
        solve = {f.name: getattr(self, f.name) for f in fields(SolveConfig)}
        return AppConfig(**solve, tensorboard=False)


@dataclass(frozen=True)
class Job:
    """An entry point: its schema, ``conf/<yaml>.yaml``, and its usage line."""

    schema: type
    yaml: str
    usage: str


#: Every entry point of ``scripts/``, by script name.
JOBS = {
    "optimize": Job(AppConfig, "config", "python scripts/optimize.py char=思"),
    "simulate": Job(SimulateConfig, "simulate", "python scripts/simulate.py trajectory=X out=Y"),
    "calibrate": Job(CalibrateConfig, "calibrate", "python scripts/calibrate.py measurements=FILE"),
    "robot": Job(RobotJobConfig, "robot_job", "python scripts/robot.py run_dir=DIR"),
    "write_twin": Job(TwinJobConfig, "write_twin", "python scripts/write_twin.py run_dir=DIR"),
    "diagnose": Job(DiagnoseJobConfig, "diagnose", "python scripts/diagnose.py run_dir=DIR"),
    "validate": Job(ValidateJobConfig, "validate", "python scripts/validate_sim2real.py"),
    "dataset": Job(DatasetJobConfig, "dataset", "python scripts/dataset.py out=DIR chars=embedded"),
}


def read_job(name: str, cfg: DictConfig) -> Any:
    """The composed config of job ``name`` as its checked dataclass; a key left ``???``
    is one line naming it, with the job's usage."""
    job = JOBS[name]
    for f in fields(job.schema):
        if f.default is MISSING and OmegaConf.is_missing(cfg, f.name):
            raise TorchcalliError(f"{f.name} is missing: {job.usage}")
    out = as_config(job.schema, cfg, f"{name} config")
    out.check()
    return out


def store_configs() -> None:
    """Store every job's schema (``<yaml>_schema``) and the config groups' schemas in
    Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    for job in JOBS.values():
        cs.store(name=f"{job.yaml}_schema", node=job.schema)
    for kind, (config, _) in BRUSHES.items():
        cs.store(group="brush", name=f"{kind}_schema", node=config)
    cs.store(group="robot", name="panda_schema", node=RobotConfig)
    cs.store(group="twin", name="twin_schema", node=TwinConfig)
