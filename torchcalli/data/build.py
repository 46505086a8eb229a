"""The dataset job behind ``scripts/dataset.py``: many characters optimised into shards.

The characters are cut into batches of ``batch_size`` (one Ray task each: one LM
batch of all their strokes and orders on one device) and the batches into shards
of about ``shard_size`` characters. A shard is written, atomically, once all its
batches are done, and then the index (``index.jsonl``, one row a character) is
rewritten with its rows. A job that is killed loses only the shards it had not
written; run again with the same settings, it skips the written ones and redoes
the others batch for batch, so its numbers are those of an uninterrupted run.
While it runs the job holds ``job.lock`` in ``out`` (its pid and host): a second
job on the same ``out`` is refused, since the two would mix their settings and
shards. Each index row records its shard's sha256; a resumed job redoes a shard
that is missing or damaged, and the loader refuses one.

Per character a shard holds (keys ``U+XXXX/<name>``, safetensors):
``orders`` (S,) int64, ``nodes`` (S, 3, 9) padded CGL node values in mm,
``trajectory`` (S, M, 3) mm, and the stroke images on the optimisation canvas,
``reference`` and ``optimized`` (S, H, W), as uint8 (255 is full ink); the
header's metadata holds its metrics (``Result.metrics``) as JSON under ``U+XXXX``.
"""

from __future__ import annotations

import json
import os
import resource
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchcalli.chars import (
    FETCHED_NAME,
    FULL_COUNT,
    cache_dir,
    embedded_characters,
    fetch,
    load_character,
    parse_name,
)
from torchcalli.config import AppConfig
from torchcalli.errors import TorchcalliError, first_line
from torchcalli.io import atomic_write, atomic_write_text, file_digest, parse_json, read_json

if TYPE_CHECKING:  # the job schema is registered with the others, above this module
    from torchcalli.jobs import DatasetJobConfig

INDEX = "index.jsonl"
SETTINGS = "settings.json"
SHARD = "shard-{:05d}.safetensors"
LOCK = "job.lock"
#: What a shard holds per character (``breaks`` is newer: old shards lack it).
TENSORS = ("orders", "nodes", "trajectory", "reference", "optimized")
#: The settings a resumed job must share with the run it resumes.
_KEPT = ("canvas", "data", "optimize", "schedule", "solver", "splat", "brush", "seed")


@dataclass
class RayConfig:
    """Where the tasks run (``ray:``).

    Attributes:
        address: None starts a local Ray inside the job (all cores, or ``num_cpus``);
            ``auto`` joins the cluster this machine belongs to; ``ray://host:10001``
            a remote one.
        num_cpus: cores of the local Ray (None: all); each task takes one.
        gpus_per_task: GPUs a task takes; None: 1 where the job's machine has CUDA.
    """

    address: str | None = None
    num_cpus: int | None = None
    gpus_per_task: float | None = None


# --------------------------------------------------------------------------- characters


def resolve_chars(spec: str, source: str = "auto") -> list[str]:
    """The characters ``chars=`` names, in order and each once.

    ``all`` is the full database (fetched with npm when missing), ``embedded``
    the characters shipped with the package, a path a UTF-8 file of characters
    (whitespace between them is ignored), anything else the characters typed.
    Every character is checked to exist before any work.
    """
    spec = str(spec).strip()
    if not spec:
        raise TorchcalliError("chars is empty: give all, embedded, characters or a file")
    if spec == "all":
        folder = cache_dir() / FETCHED_NAME
        if not folder.is_dir():
            print(f"chars=all: fetching the full database ({FULL_COUNT:,} characters) with npm")
            folder = fetch()
        chars = sorted(p.stem for p in folder.glob("*.json") if len(p.stem) == 1)
        source = str(folder)
    elif spec == "embedded":
        chars = embedded_characters()
    elif os.sep in spec or Path(spec).is_file():
        path = Path(spec)
        try:
            text = path.read_text(encoding="utf-8-sig")  # a byte order mark is not a character
        except FileNotFoundError:
            raise TorchcalliError(f"chars file {path} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise TorchcalliError(f"cannot read the chars file {path}: {first_line(exc)}") from None
        chars = [c for c in text if not c.isspace()]
    else:
        chars = [parse_name(c) for c in spec if not c.isspace()]
    chars = list(dict.fromkeys(chars))
    if not chars:
        raise TorchcalliError(f"chars={spec!r} names no character")
    for c in chars:
        if not c.isprintable():
            raise TorchcalliError(f"chars holds {c!r}, which is not a character")
    if spec not in ("all", "embedded"):
        for c in chars:
            load_character(c, source=source)  # an unknown one: its own clear message
    return chars


# --------------------------------------------------------------------------- the task


def _key(char: str, name: str) -> str:
    return f"U+{ord(char):04X}/{name}"


def _as_uint8(images: torch.Tensor) -> torch.Tensor:
    return (images.detach().clamp(0, 1) * 255).round().to(torch.uint8).cpu()


def optimize_batch(chars: list[str], app: AppConfig) -> list[dict]:
    """Optimise ``chars`` in one batch; per character its tensors and index row.

    A character that cannot be loaded or solved is returned with ``status``
    ``failed`` and the reason, and the others go on (the batch is solved again
    without it).
    """
    from torchcalli.optimize import optimize_loaded, setup

    torch.set_num_threads(1)  # one core a task: the job runs a task on every core
    t0 = time.perf_counter()
    su = setup(app)
    rows: dict[str, dict] = {}
    loaded = []
    for c in chars:
        try:
            loaded.append(load_character(c, source=app.data.source))
        except TorchcalliError as exc:
            rows[c] = _failed(c, str(exc))
    try:
        results = optimize_loaded(loaded, su) if loaded else []
    except (TorchcalliError, RuntimeError, ValueError):  # find which one, alone
        results = []
        for character in loaded:
            try:
                results += optimize_loaded([character], su)
            except (TorchcalliError, RuntimeError, ValueError) as exc:
                rows[character.char] = _failed(character.char, first_line(exc))
    share = (time.perf_counter() - t0) / max(len(chars), 1)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # this worker's
    for r in results:
        rows[r.char] = {
            "row": {
                "char": r.char,
                "codepoint": f"U+{ord(r.char):04X}",
                "strokes": len(r.orders),
                "orders": r.orders.tolist(),
                "iou_128": r.metrics["iou"]["optimized"],
                "iou_512": r.metrics["iou_512"]["optimized"],
                "time_s": share,
                "peak_rss_mib": peak_mib,
                "status": "ok",
            },
            "tensors": {
                _key(r.char, "orders"): r.orders.to(torch.int64).cpu(),
                _key(r.char, "nodes"): r.nodes.detach().cpu(),
                _key(r.char, "breaks"): _breaks_tensor(r.stroke_breaks()),
                _key(r.char, "trajectory"): r.trajectory.detach().cpu(),
                _key(r.char, "reference"): _as_uint8(r.reference),
                _key(r.char, "optimized"): _as_uint8(r.optimized),
            },
            "metrics": json.dumps(r.metrics, ensure_ascii=False),
        }
    return [rows[c] for c in chars]


def _breaks_tensor(breaks: list[tuple[float, ...]]) -> Tensor:
    """(S, P_max + 1) float64 breaks of each stroke's pieces, -1 after its last."""
    out = torch.full((len(breaks), max(len(b) for b in breaks)), -1.0, dtype=torch.float64)
    for s, b in enumerate(breaks):
        out[s, : len(b)] = torch.tensor(b, dtype=torch.float64)
    return out


def _failed(char: str, reason: str) -> dict:
    row = {"char": char, "codepoint": f"U+{ord(char):04X}", "status": "failed", "reason": reason}
    return {"row": row, "tensors": {}, "metrics": None}


# --------------------------------------------------------------------------- the job


def read_index(out: str | os.PathLike) -> list[dict]:
    """The rows of ``out/index.jsonl``, each checked to be a row of this job.

    A row: ``char``, ``codepoint``, ``strokes``, ``orders``, ``iou_128``,
    ``iou_512``, ``time_s``, ``status`` (``ok`` or ``failed`` with its
    ``reason``), ``shard`` (the file of its tensors, a name in ``out``; None
    where it failed), ``sha256`` (the shard file's, as written; rows written
    before it lack it) and ``part`` (the shard's number). A line that is not
    such a row, or a shard outside ``out``, is refused naming the line: the
    index is damaged or not this job's, and nothing of it is trusted.
    """
    out = Path(out)
    path = out / INDEX
    if not path.is_file():
        return []
    rows = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        try:
            row = parse_json(line, f"{path}:{lineno}")
        except TorchcalliError:
            raise TorchcalliError(f"{path}:{lineno} is not a JSON line: a damaged index") from None
        problem = _row_problem(row)
        if problem:
            raise TorchcalliError(
                f"{path}:{lineno} is not a row of this index ({problem}): "
                "the index is damaged or foreign"
            )
        rows.append(row)
    return rows


def _row_problem(row) -> str | None:
    """What makes ``row`` no index row of this job, or None; only the keys read here."""
    if not isinstance(row, dict):
        return f"a JSON {type(row).__name__}, not an object"
    ok = row.get("status") == "ok"
    kinds = {"char": str, "codepoint": str, "status": str, "part": int, "shard": (str, type(None))}
    if ok:
        kinds |= {"shard": str, "strokes": int, "iou_512": (int, float)}
    for key, kind in kinds.items():
        if key not in row:
            return f"no {key!r}"
        if not isinstance(row[key], kind) or isinstance(row[key], bool):
            return f"{key!r} is {row[key]!r}"
    if row["status"] not in ("ok", "failed"):
        return f"'status' is {row['status']!r}, not ok or failed"
    if row["part"] < 0:
        return f"'part' is {row['part']}"
    shard = row["shard"]
    if shard is not None and (shard in ("", ".", "..") or any(c in shard for c in "/\\\0")):
        return f"shard {shard!r} is not a file name in the dataset's folder"
    if not isinstance(row.get("sha256", ""), (str, type(None))):
        return f"'sha256' is {row['sha256']!r}"
    return None


def check_shards(out: str | os.PathLike, rows: list[dict]) -> dict[str, str]:
    """The shards of ``rows`` that cannot be trusted, each with why (``is missing``,
    ``is damaged: ...``).

    A shard is trusted when its sha256 is the one its rows recorded and safetensors
    opens it and finds each row's tensors and metrics. Rows written before the
    checksum have only the second check (which catches a truncated file).
    """
    from safetensors import SafetensorError, safe_open

    out = Path(out)
    by_shard: dict[str, list[dict]] = {}
    for r in rows:
        if r["shard"] is not None:
            by_shard.setdefault(r["shard"], []).append(r)
    bad = {}
    for shard, its in by_shard.items():
        path = out / shard
        if not path.is_file():
            bad[shard] = "is missing"
            continue
        recorded = {r.get("sha256") for r in its} - {None}
        if recorded and recorded != {file_digest(path)}:
            bad[shard] = "is damaged: its sha256 is not the one the index recorded"
            continue
        try:
            with safe_open(str(path), framework="pt") as f:
                keys, meta = set(f.keys()), f.metadata() or {}
        except (SafetensorError, OSError) as exc:
            bad[shard] = f"is damaged: {first_line(exc)}"
            continue
        for r in its:
            cp = r["codepoint"]
            if r["status"] == "ok" and (
                cp not in meta or any(f"{cp}/{n}" not in keys for n in TENSORS)
            ):
                bad[shard] = f"is damaged: it lacks the tensors of {cp} the index names"
                break
    return bad


def _settings(job: DatasetJobConfig, chars: list[str]) -> dict:
    kept = {k: asdict(v) if hasattr(v, "__dataclass_fields__") else v for k, v in vars(job).items()}
    return {
        "chars": "".join(chars),
        "batch_size": job.batch_size,
        "shard_size": job.shard_size,
        **{k: kept[k] for k in _KEPT},
    }


def _check_out(out: Path) -> None:
    """Refuse an ``out`` that cannot be written."""
    if out.exists() and not out.is_dir():
        raise TorchcalliError(f"out={out} is a file: give a folder")
    parent = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(parent, os.W_OK | os.X_OK):
        raise TorchcalliError(f"out={out} is not writable ({parent} is not): choose another")


def _check_settings(out: Path, settings: dict) -> None:
    """Refuse an ``out`` that holds a dataset made with other settings (under the lock:
    another job may be writing them)."""
    path = out / SETTINGS
    if path.is_file():
        try:
            before = read_json(path)
        except TorchcalliError:
            before = None
        if not isinstance(before, dict):
            raise TorchcalliError(f"{path} is damaged: remove it or choose another out")
        keys = settings.keys() | before.keys()
        changed = sorted(k for k in keys if before.get(k) != settings.get(k))
        if changed:
            raise TorchcalliError(
                f"out={out} holds a dataset made with other settings ({', '.join(changed)}): "
                "run with the same settings to resume it, or choose another out"
            )


@contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold ``out/job.lock`` while the job runs: two jobs on one ``out`` would mix their
    settings and shards. The lock is taken over from a job of this host that is gone;
    ``out``, where the lock made it and the job left it empty, is removed again."""
    made = [p for p in (out, *out.parents) if not p.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TorchcalliError(f"cannot write into out={out}: {first_line(exc)}") from None
    lock, mine = out / LOCK, f"{os.getpid()} {socket.gethostname()}"
    try:
        _take_lock(lock, mine)
        try:
            yield
        finally:
            if _holder(lock) == mine:
                lock.unlink()
    finally:
        for p in made:  # only empty folders: rmdir refuses any other
            try:
                p.rmdir()
            except OSError:
                break


def _holder(lock: Path) -> str | None:
    """The ``pid host`` a lock file holds ("" while its job is writing it), None if gone."""
    try:
        return lock.read_text(encoding="utf-8", errors="replace").strip()
    except FileNotFoundError:
        return None


def _gone(holder: str) -> bool:
    """Whether the job a lock names ran on this host and is no longer alive."""
    pid, _, host = holder.partition(" ")
    if not pid.isdigit() or int(pid) < 1 or host != socket.gethostname():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:  # alive, someone else's
        pass
    return False


def _take_lock(lock: Path, mine: str) -> None:
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = _holder(lock)
            if holder is not None and not _gone(holder):
                _refuse(lock, holder)
            if holder is not None:  # a dead job's: set it aside, if no other job did first
                aside = lock.with_name(f"{LOCK}.{os.getpid()}")
                try:
                    os.rename(lock, aside)
                except FileNotFoundError:
                    continue
                if _holder(aside) != holder:  # another job's new lock: put it back
                    os.rename(aside, lock)
                    _refuse(lock, _holder(lock) or "")
                aside.unlink()
                print(f"{lock}: taking over the lock of job {holder}, which is gone")
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(mine + "\n")
        return
    raise TorchcalliError(f"cannot take {lock}: other jobs keep taking it")


def _refuse(lock: Path, holder: str) -> None:
    pid, _, host = holder.partition(" ")
    who = f"the job of pid {pid} on {host}" if host else "a job that has not named itself"
    raise TorchcalliError(
        f"out={lock.parent} is in use by {who} ({lock}): wait for it to end, or remove "
        "the lock if no job runs there"
    )


def _answers(address: str, timeout_s: float = 5.0) -> None:
    """Refuse at once a ``host:port`` (or ``ray://host:port``) where nothing listens; Ray
    itself would wait minutes for it."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise TorchcalliError(f"ray.address={address!r}: use auto, host:port or ray://host:port")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise TorchcalliError(
            f"the Ray cluster at {address} does not answer: {first_line(exc)}"
        ) from None


def _start_ray(cfg: RayConfig):
    try:
        import ray
    except ImportError:
        raise TorchcalliError(
            "the dataset job runs on Ray: pip install 'torchcalli[dataset]'"
        ) from None

    if cfg.address and cfg.address != "auto":
        _answers(cfg.address)
    try:
        if cfg.address:
            ray.init(address=cfg.address, log_to_driver=False, logging_level="ERROR")
        else:
            ray.init(
                num_cpus=cfg.num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                logging_level="ERROR",
            )
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        where = cfg.address or "a local Ray"
        raise TorchcalliError(f"cannot start Ray at {where}: {first_line(exc)}") from None
    return ray


def build(job: DatasetJobConfig) -> dict:
    """Optimise every character of ``job.chars`` into ``job.out``; returns a summary."""
    job.check()  # every setting before any work
    from torchcalli.optimize import setup

    setup(job.app())  # the device, the brush and the solver, before any work
    out = Path(job.out)
    chars = resolve_chars(job.chars, job.data.source)
    settings = _settings(job, chars)
    _check_out(out)
    with _locked(out):
        return _build(job, out, chars, settings)


def _build(job: DatasetJobConfig, out: Path, chars: list[str], settings: dict) -> dict:
    """:func:`build` under the lock: settings compared, written shards checked, the rest run."""
    _check_settings(out, settings)
    batches = [chars[i : i + job.batch_size] for i in range(0, len(chars), job.batch_size)]
    per_shard = max(1, job.shard_size // job.batch_size)
    shards = [batches[i : i + per_shard] for i in range(0, len(batches), per_shard)]
    rows = read_index(out)
    bad = check_shards(out, rows)
    for shard, why in bad.items():
        print(f"{out / shard} {why}: redoing it")
    lost = {r["part"] for r in rows if r["shard"] in bad}
    rows = [r for r in rows if r["part"] not in lost]
    done = {r["part"] for r in rows}
    todo = [k for k in range(len(shards)) if k not in done]
    summary = {"chars": len(chars), "shards": len(shards), "resumed": len(shards) - len(todo)}
    t0 = time.perf_counter()
    if todo:
        rows = _run_shards(job, out, shards, todo, rows, settings)
    summary["time_s"] = time.perf_counter() - t0
    summary["ok"] = sum(r["status"] == "ok" for r in rows)
    summary["failed"] = sum(r["status"] == "failed" for r in rows)
    return summary


def _run_shards(job, out: Path, shards, todo, rows: list[dict], settings: dict) -> list[dict]:
    gpus = job.ray.gpus_per_task
    if gpus is None:
        gpus = 1.0 if torch.cuda.is_available() and not job.ray.address else 0.0
    ray = _start_ray(job.ray)
    try:
        if not (out / SETTINGS).is_file():  # out is made once Ray runs
            text = json.dumps(settings, ensure_ascii=False, indent=1)
            try:
                atomic_write_text(out / SETTINGS, text)
            except OSError as exc:
                raise TorchcalliError(f"cannot write into out={out}: {first_line(exc)}") from None
        task = ray.remote(num_cpus=1, num_gpus=gpus)(optimize_batch)
        app = job.app()
        pending = {}
        for k in todo:
            for b, batch in enumerate(shards[k]):
                pending[task.remote(batch, app)] = (k, b)
        parts: dict[int, dict[int, list[dict]]] = {k: {} for k in todo}
        bar = _progress(job, total=sum(map(len, sum(shards, []))), done=len(rows))
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            k, b = pending.pop(ready[0])
            try:
                parts[k][b] = ray.get(ready[0])
            except Exception as exc:  # a worker that died: the job cannot go on
                raise TorchcalliError(f"a task of shard {k} failed: {first_line(exc)}") from None
            bar.update(len(parts[k][b]))
            if len(parts[k]) == len(shards[k]):
                finished = parts.pop(k)
                items = [item for b in sorted(finished) for item in finished[b]]
                rows = _write_shard(out, k, items, rows)
        bar.close()
    finally:
        ray.shutdown()
    return rows


def _progress(job, total: int, done: int):
    from tqdm import tqdm

    return tqdm(
        total=total, initial=done, unit="char", disable=not job.progress, dynamic_ncols=True
    )


def _write_shard(out: Path, k: int, items: list[dict], rows: list[dict]) -> list[dict]:
    """Write shard k whole, then the index with its rows; returns all rows."""
    from safetensors.torch import save_file

    name = SHARD.format(k)
    tensors = {key: t.contiguous() for item in items for key, t in item["tensors"].items()}
    # each character's metrics (what optimize_character gives) as JSON in the header
    meta = {i["row"]["codepoint"]: i["metrics"] for i in items if i["metrics"] is not None}
    sha = None
    if tensors:
        atomic_write(out / name, lambda p: save_file(tensors, str(p), metadata=meta))
        sha = file_digest(out / name)  # what resume and loader check it against
    new = [
        {
            **i["row"],
            "shard": name if i["tensors"] else None,
            "sha256": sha if i["tensors"] else None,
            "part": k,
        }
        for i in items
    ]
    rows = sorted([*rows, *new], key=lambda r: r["part"])
    text = "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows)
    atomic_write_text(out / INDEX, text)
    return rows


__all__ = [
    "RayConfig",
    "build",
    "check_shards",
    "optimize_batch",
    "read_index",
    "resolve_chars",
]
