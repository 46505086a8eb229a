#!/usr/bin/env python
"""Diagnose the sim-to-real gap of written characters.

    python scripts/diagnose.py run_dir=DIR observed=SCAN [out_dir=...]
    python scripts/diagnose.py char=思 simulated=SIM observed=SCAN [out_dir=...]
    python scripts/diagnose.py scans=SCANS.yaml [out_dir=...] [fit=false]

Any form takes ``effects=EFFECTS.yaml`` (another diagnosis's ``effects.yaml``):
its effects are applied unchanged to each scan and ``diagnosis.json`` reports
the registered gap without and with them under ``given_effects``.

SCAN is a PNG or JPEG of the written character (white paper, dark ink, the
character box's framing; a small misalignment and another resolution are
allowed). The first form diagnoses against the simulation of the run in DIR
(``scripts/optimize.py``'s run directory) and writes ``DIR/diagnosis/`` (or
``out_dir``). The second recovers a trajectory that paints SIM (another
simulation of the same writing, e.g. the paper authors') under this project's
model, then diagnoses against it, writing into ``out_dir`` (default
``outputs/diagnose/<char>-<scan>``) the recovered run and its ``diagnosis/``.
A diagnosis folder holds ``diagnosis.json``, ``report.md`` with its maps,
``effects.yaml`` (for ``optimize.py sim2real.effects=...``) and TensorBoard events;
its ``decomposition`` takes the gap apart (:mod:`torchcalli.sim2real.decompose`).

The third form takes several scans, of one trajectory written several times and
of several characters. SCANS.yaml (paths relative to its folder)::

    entries:
      - char: 思
        simulated: si_simulation/simu_opt_dynamicBrush.png   # or run_dir: DIR
        observed: [scans/Si-opt-dynamic1.png, scans/Si-opt-dynamic2.png]
        rescans: [[scans/Si-opt-dynamic1.png, scans/Si-opt-dynamic3.png]]  # optional
        name: si                                               # optional folder name

``observed=[A.png,B.png]`` (or ``rescans=``) in the first two forms is a one-entry
SCANS.yaml. It writes into ``out_dir`` (default ``outputs/diagnose/<yaml stem>``,
or ``<char>-<scan>`` for the shorthand)::

    diagnosis.json       {"entries": [{"char", "observed", "decomposition", "diagnoses"}],
                          "shared": the shared fit (several characters) or null}
    shared_effects.yaml  the effects that shrank the scans' held-out strokes most,
                         fitted once over all of them (held out by character), for
                         sim2real.effects=; a scan whose own verdict names nothing
                         beyond the registration names them where they shrink its
                         error by diagnose.min_shrink, fitted on the other characters
    report.md            the decomposition of every entry: one table, one figure
    decomposition.png
    <name>/              per entry: the recovered run (simulated:), and per scan
      diagnosis-<scan>/  its diagnosis folder as above (not with fit=false)

Every scan is checked and registered before any output is written. A user
error prints one line and exits 2, with nothing written.
"""

from __future__ import annotations

from pathlib import Path

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors
from torchcalli.jobs import DiagnoseJobConfig

KEYS = ("char", "run_dir", "observed", "rescans", "out_dir", "simulated", "scans", "effects")
prepare_argv(KEYS, schema=DiagnoseJobConfig)  # char=思 and paths as typed
quiet_hydra()  # this job writes only its own outputs: no Hydra run folder, no log file

import hydra
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from torchcalli.errors import TorchcalliError
from torchcalli.io import atomic_dir, check_output_dir
from torchcalli.jobs import read_job, store_configs
from torchcalli.sim2real.fit import DiagnoseConfig
from torchcalli.sim2real.report import DIAGNOSIS

#: The output kind of the second form's folder: a recovered run and its diagnosis.
RECOVERED = "diagnose"

store_configs()


def _path(value: str | None, key: str) -> Path:
    if not value:
        raise TorchcalliError(f"{key}=... is missing: {__doc__.splitlines()[2].strip()}")
    return Path(to_absolute_path(str(value)))


@hydra.main(version_base="1.3", config_path="../conf", config_name="diagnose")
@user_errors
def main(cfg: DictConfig) -> None:
    job: DiagnoseJobConfig = read_job("diagnose", cfg)  # every setting, before any work
    given = None
    if job.effects and not job.fit:
        raise TorchcalliError("effects=... needs fit=true: the given effects apply to each fit")
    if job.effects:
        from torchcalli.effects import load_effects

        given = load_effects(_path(job.effects, "effects"))
    if job.scans:
        if job.run_dir or job.char or job.simulated or job.observed or job.rescans:
            raise TorchcalliError("give scans=SCANS.yaml alone: its entries name their scans")
        from torchcalli.sim2real.decompose import read_entries

        scans = _path(job.scans, "scans")
        default = Path("outputs") / "diagnose" / scans.stem
        entries_multi(read_entries(scans), job, default, given)
        return
    if job.run_dir and (job.char or job.simulated):
        raise TorchcalliError("give either run_dir=DIR or char=... simulated=SIM, not both")
    if not job.run_dir and not job.char:
        raise TorchcalliError("give run_dir=DIR, or char=... simulated=SIM for a real scan")
    observed = job.observed
    if isinstance(observed, list) and len(observed) == 1:
        observed = observed[0]
    if isinstance(observed, list) or job.rescans:
        from torchcalli.sim2real.decompose import make_entry

        item = {"observed": observed, "rescans": job.rescans}
        if job.run_dir:
            from torchcalli.pipeline import load_run

            item |= {
                "run_dir": str(job.run_dir),
                "char": load_run(_path(job.run_dir, "run_dir"))[0].char,
            }
        else:
            item |= {"simulated": _path(job.simulated, "simulated"), "char": str(job.char)}
        entry = make_entry(item, Path(to_absolute_path(".")), 0)
        default = Path("outputs") / "diagnose" / f"{entry.char}-{entry.observed[0].stem}"
        entries_multi([entry], job, default, given)
        return
    single(job, _path(observed, "observed"), given)


def single(job: DiagnoseJobConfig, scan: Path, given: list | None) -> None:
    """One scan: today's diagnosis folder, with its decomposition."""
    from torchcalli.sim2real.decompose import decompose, register_scans
    from torchcalli.sim2real.diagnose import diagnose, simulated_ink
    from torchcalli.sim2real.report import write_diagnosis
    from torchcalli.sim2real.scan import load_scan, resample

    key = "out_dir" if job.out_dir else "the default out_dir"
    if job.run_dir:  # DIR/diagnosis, or out_dir: a diagnosis folder
        run_dir = _path(job.run_dir, "run_dir")
        out = Path(to_absolute_path(job.out_dir)) if job.out_dir else run_dir / "diagnosis"
        check_output_dir(out, DIAGNOSIS, key)
    else:  # out_dir: the recovered run with its diagnosis
        from torchcalli.chars import load_character

        character = load_character(str(job.char))
        default = Path("outputs") / "diagnose" / f"{character.char}-{scan.stem}"
        out = Path(to_absolute_path(job.out_dir or str(default)))
        check_output_dir(out, RECOVERED, key)
    observed = load_scan(scan)
    if job.run_dir:
        from torchcalli.pipeline import load_run

        result, app = load_run(run_dir)
        recovered = None
        reference = simulated_ink(result, app)[1]
    else:
        from torchcalli.config import AppConfig
        from torchcalli.sim2real.diagnose import recover_trajectory

        simulated = load_scan(_path(job.simulated, "simulated"))
        app = AppConfig(char=character.char, tensorboard=False)
        reference = resample(simulated, int(app.canvas.eval_pixels))
        result, reg = recover_trajectory(character, simulated, app)
        recovered = (character, reg)
    diagnosis = diagnose(result, app, observed, job.diagnose, given)
    raw, registered, _ = register_scans(
        [observed], reference, float(app.canvas.size_mm), result.char, [str(scan)]
    )
    diagnosis.report["decomposition"] = decompose(reference, raw, registered, [0]).to_dict()
    if recovered is None:
        write_diagnosis(out, diagnosis, tensorboard=bool(job.tensorboard), key=key)
        where = out
    else:
        character, reg = recovered

        def fill(tmp: Path) -> None:
            _write_run(tmp, result, character, app)
            write_diagnosis(tmp / "diagnosis", diagnosis, tensorboard=bool(job.tensorboard))

        atomic_dir(out, fill, RECOVERED, key)
        where = out / "diagnosis"
    v = diagnosis.report["verdict"]
    g = diagnosis.report["gap"]
    effects = f" ({', '.join(v['effects'])})" if v["effects"] else ""
    print(
        f"{result.char}: {v['primary']}{effects}; IoU {g['iou']:.3f}, contour "
        f"{g['contour_mm']['mean']:.2f} mm, {diagnosis.report['time_s']['total']:.1f} s"
    )
    _print_given(diagnosis.report)
    print(f"outputs: {where}")


def _print_given(report: dict) -> None:
    given = report["given_effects"]
    if given is not None:
        print(
            f"given effects: registered gap {given['gap_before']:.1f} -> "
            f"{given['gap_after']:.1f} ({100 * given['shrink']:.0f} % shrink)"
        )


def _write_run(folder: Path, result, character, app) -> None:
    """The recovered run's images, tensors and metrics, as optimize.py writes a run."""
    from torchcalli.optimize import render_result, setup
    from torchcalli.pipeline import write_metrics, write_outputs

    write_outputs(folder, result, render_result(result, character, setup(app)))
    write_metrics(folder, result.metrics)


def entries_multi(
    entries: list,
    job: DiagnoseJobConfig,
    default: Path,
    given: list | None,
) -> None:
    """Several scans and entries: the decomposition of each, and each scan's diagnosis."""
    import time

    from torchcalli.sim2real.decompose import prepare
    from torchcalli.sim2real.diagnose import diagnose
    from torchcalli.sim2real.report import write_decomposition

    t0 = time.perf_counter()
    key = "out_dir" if job.out_dir else "the default out_dir"
    out = Path(to_absolute_path(job.out_dir or str(default)))
    check_output_dir(out, RECOVERED, key)
    prepared = [prepare(e) for e in entries]  # every scan read, checked and registered
    rows, written = [], []
    for p in prepared:
        diagnoses = []
        if job.fit:
            result, app, character = p.run()
            for path, scan in zip(p.entry.observed, p.scans, strict=True):
                diagnoses.append((path, diagnose(result, app, scan, job.diagnose, given)))
        else:
            result = app = character = None
        rows.append(p.summary([(path, d.report) for path, d in diagnoses]))
        written.append((p, result, app, character, diagnoses))
    shared = _shared([(p.entry.char, d) for p, *_, ds in written for _, d in ds], job.diagnose)
    if shared is not None:  # each scan under the effects fitted on the other characters
        from torchcalli.sim2real.shared import shared_verdicts

        shared_verdicts([d for row in rows for d in row["diagnoses"]], shared, job.diagnose)
    summary = {
        "entries": rows,
        "shared": None
        if shared is None
        else {k: shared[k] for k in ("effects", "heldout", "scans", "shrink")},
        "time_s": {"total": time.perf_counter() - t0},
    }

    def fill(tmp: Path) -> None:
        from torchcalli.sim2real.report import write_diagnosis

        for p, result, app, character, diagnoses in written:
            folder = tmp / p.entry.name
            folder.mkdir()
            if diagnoses and p.entry.simulated is not None:
                _write_run(folder, result, character, app)
            for name, (_, d) in zip(p.folders()[: len(diagnoses)], diagnoses, strict=True):
                write_diagnosis(folder / name, d, tensorboard=bool(job.tensorboard))
        write_decomposition(tmp, summary)
        if shared is not None:
            from torchcalli.effects import save_effects

            (tmp / "shared_effects.yaml").write_text(
                save_effects(shared["values"]), encoding="utf-8"
            )

    atomic_dir(out, fill, RECOVERED, key)
    for row in rows:
        dec = row["decomposition"]
        parts = ", ".join(
            f"{k} {dec[k]:.3f}"
            for k in ("registration", "systematic", "random", "measurement")
            if dec[k] is not None
        )
        ceiling = "-" if dec["ceiling_iou"] is None else f"{dec['ceiling_iou']:.3f}"
        print(f"{row['name']}: gap {dec['gap']:.3f} = {parts}; ceiling IoU {ceiling}")
    if shared is not None:
        held = ", ".join(f"{h['char']} {100 * h['shrink']:.0f} %" for h in shared["heldout"])
        names = ", ".join(e["name"] for e in shared["effects"])
        print(f"shared effects ({names}), each character held out: {held}")
    print(f"outputs: {out} ({summary['time_s']['total']:.1f} s)")


def _shared(diagnosed: list, settings: DiagnoseConfig) -> dict | None:
    """The effects that shrank the scans' held-out strokes most (but the registration),
    fitted once over all of them, each character held out in turn; None with one
    character or no effect that shrank them."""
    import torch

    from torchcalli.sim2real.shared import fit_shared, shared_names

    names = shared_names([d.report for _, d in diagnosed], settings)
    if len({c for c, _ in diagnosed}) < 2 or not names:
        return None
    scans = [(c, d.scene, torch.from_numpy(d.observed_small)) for c, d in diagnosed]
    return fit_shared(scans, names, settings)


if __name__ == "__main__":
    run_hydra(main)
