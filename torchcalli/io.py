"""Files: atomic output (a file is written whole or not at all, a run directory is
marked until it is) and the reading of a user's files, each refused in one line."""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from torch import Tensor

from torchcalli.errors import TorchcalliError, first_line
from torchcalli.schedule import Schedule, saved_schedule


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Write ``path`` through a temporary file in the same folder, then rename.

    Args:
        path: the final file.
        write: called with a temporary path to fill (any writer: ``cv2.imwrite``,
            ``torch.save``, ``Path.write_text``, ...).
    Returns:
        The final path. On any error the temporary file is removed and ``path``
        is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        # mkstemp makes the file private (0600); give it the mode a plain open() would
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path


def file_digest(path: str | os.PathLike, algorithm: str = "sha256") -> str:
    """The hex digest of a file's bytes by a ``hashlib`` algorithm, read in blocks."""
    import hashlib

    with open(path, "rb") as f:
        return hashlib.file_digest(f, algorithm).hexdigest()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write a UTF-8 text file atomically."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write a binary file atomically."""
    return atomic_write(path, lambda p: p.write_bytes(data))


#: The file that marks a folder as a torchcalli output; it holds the kind of output
#: (``run``, ``diagnosis``, ``diagnose``, ``twin``): a tool replaces only its own kind.
OUTPUT_MARKER = ".torchcalli-output"

#: A name from the settings (``twin.name``): a folder name, never a path.
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")


def check_name(value: object, key: str) -> str:
    """``value`` as a plain folder name (letters, digits, ``_ . -``), else a one-line error."""
    text = str(value) if value is not None else ""
    if not _NAME.match(text) or set(text) <= {"."}:
        raise TorchcalliError(
            f"{key}={text!r} is not a plain name: use letters, digits, '_', '.' and '-', "
            "no '/' and not '..'"
        )
    return text


def output_kind(path: str | os.PathLike) -> str | None:
    """The kind of torchcalli output a folder holds (its marker), or None."""
    marker = Path(path) / OUTPUT_MARKER
    try:
        return marker.read_text(encoding="utf-8").strip() if marker.is_file() else None
    except OSError:
        return None


def check_output_dir(
    path: str | os.PathLike, kind: str, key: str | None = None, ours: bool = False
) -> Path:
    """Refuse ``path`` as the output folder of ``kind`` unless nothing of the user's is lost.

    Allowed: a new folder (under folders only), an empty one, one marked as an
    earlier output of the same ``kind``, or one the caller knows as its own
    (``ours``). Refused in one line naming ``key`` (``out_dir``): a file, a folder
    under a file, the current directory or a folder above it, and any other folder
    with content (a run directory, a project, another tool's output).
    """
    path = Path(path).absolute()
    where = f"{key}={path}" if key else str(path)
    for parent in reversed(path.parents):
        if parent.exists() and not parent.is_dir():
            raise TorchcalliError(f"{where} lies under the file {parent}: choose a folder")
    cwd = Path.cwd().resolve()
    real = path.resolve()
    if real == cwd or real in cwd.parents:
        raise TorchcalliError(f"{where} is the current directory or holds it: choose a new folder")
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise TorchcalliError(f"{where} is a file, not a folder: choose a new folder")
    held = output_kind(path) if path.is_dir() else None
    if path.is_dir() and held != kind and not ours and any(path.iterdir()):
        what = f"a {held} output" if held else "files that are not an earlier output of this tool"
        raise TorchcalliError(
            f"{where} holds {what}: choose a new folder, or remove it if it can go"
        )
    return path


#: What a run directory's jobs write into it (``optimize.py`` and the tools that read
#: the run); a new run in the same folder replaces these and keeps anything else.
RUN = "run"
RUN_OUTPUTS = (
    "reference.png",
    "initial.png",
    "optimized.png",
    "overlay_initial.png",
    "overlay.png",
    "summary.png",
    "strokes",
    "result.pt",
    "trajectory.json",
    "metrics.json",
    "tensorboard",
    "robot",
    "twin",
    "diagnosis",
)
_HYDRA_OWN = (".hydra",)


def _hydra_own(p: Path) -> bool:
    return p.name in _HYDRA_OWN or p.suffix == ".log"


def check_run_dir(path: str | os.PathLike, key: str = "hydra.run.dir") -> Path:
    """Refuse ``path`` as a run directory unless it is new, holds only Hydra's files
    (``.hydra/``, logs) or is an earlier run (its marker, or a ``result.pt``).

    Never the current directory, a folder above it, a file or a folder under a file.
    """
    path = Path(path).absolute()
    ours = path.is_dir() and (
        (path / "result.pt").is_file()
        or (path / INCOMPLETE).is_file()
        or all(_hydra_own(p) for p in path.iterdir())
    )
    return check_output_dir(path, RUN, key, ours=ours)


def start_run_dir(path: str | os.PathLike) -> Path:
    """Mark ``path`` (checked by :func:`check_run_dir`) as a run directory and remove an
    earlier run's outputs there (:data:`RUN_OUTPUTS`, e.g. its ``twin/`` scans); other
    files stay."""
    import shutil

    path = check_run_dir(path)
    path.mkdir(parents=True, exist_ok=True)
    for name in RUN_OUTPUTS:
        old = path / name
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old)
        elif old.exists() or old.is_symlink():
            old.unlink()
    atomic_write_text(path / OUTPUT_MARKER, RUN + "\n")
    return path


def atomic_dir(
    path: str | os.PathLike, fill: Callable[[Path], None], kind: str, key: str | None = None
) -> Path:
    """Write a whole folder of outputs of ``kind``: ``fill`` fills a temporary sibling,
    which then replaces ``path``.

    ``path`` must pass :func:`check_output_dir` (a new or empty folder, or an earlier
    output of the same kind); the new folder holds the marker of ``kind``. On any
    error the temporary folder is removed and ``path`` is left as it was.
    """
    import shutil

    path = check_output_dir(path, kind, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        fill(tmp)
        (tmp / OUTPUT_MARKER).write_text(kind + "\n", encoding="utf-8")
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            os.replace(path, old / path.name)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


@contextmanager
def c_stderr_silenced() -> Iterator[None]:
    """Within it, what C libraries write to stderr is dropped (libpng's "Read Error"
    before cv2 returns None for a damaged PNG): the caller refuses the file in one line."""
    sys.stderr.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def load_torch(path: str | os.PathLike, map_location="cpu"):
    """A torch file's contents, loaded without running code from it (weights_only).

    A missing, corrupt or foreign file is a user error of one line. Torch's own
    advice for a failed safe load (load it unsafely) is wrong for a user's file and
    is not repeated, nor are its warnings while reading one (a plain pickle's
    protocol), which would print before that line.
    """
    path = Path(path)
    if not path.is_file():
        raise TorchcalliError(f"{path} does not exist")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt or foreign file
        text = str(exc)
        if "Weights only load failed" in text or "weights_only" in text:
            why = "it holds objects other than tensors and plain containers, or is damaged"
        else:
            why = first_line(exc)
        raise TorchcalliError(f"{path} is not a readable torch file: {why}") from None


def parse_json(text: str, where: str, what: str = "not valid JSON"):
    """``json.loads(text)``; bad JSON is a one-line user error: ``where: what (why)``.

    Python's parser recurses once per level of nesting, so nesting is limited to
    what it reads (about a thousand levels; torchcalli's own files nest 4): a
    deeper file is refused here instead of ending in a RecursionError traceback.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        why = str(exc)
    except RecursionError:
        why = "nested too deeply"
    raise TorchcalliError(f"{where}: {what} ({why})")


def read_json(path: str | os.PathLike, what: str = "not valid JSON"):
    """The JSON of a user's file (:func:`parse_json`); a UTF-8 byte order mark is skipped."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TorchcalliError(f"{path}: {what} (not UTF-8: {exc.reason})") from None
    except OSError as exc:
        raise TorchcalliError(f"cannot read {path}: {exc.strerror or exc}") from None
    return parse_json(text, str(path), what)


#: The file that marks a run directory whose job has not finished; it holds the reason.
INCOMPLETE = "INCOMPLETE"


def mark_incomplete(run_dir: str | os.PathLike, reason: str) -> Path:
    """Mark ``run_dir`` incomplete, with ``reason`` (one line) in its ``INCOMPLETE`` file."""
    return atomic_write_text(Path(run_dir) / INCOMPLETE, " ".join(reason.split()) + "\n")


def mark_complete(run_dir: str | os.PathLike) -> None:
    """Remove the ``INCOMPLETE`` marker of ``run_dir`` (every output is whole)."""
    (Path(run_dir) / INCOMPLETE).unlink(missing_ok=True)


def check_complete(run_dir: str | os.PathLike) -> None:
    """Refuse a run directory marked ``INCOMPLETE``, naming the reason it holds."""
    marker = Path(run_dir) / INCOMPLETE
    if marker.is_file():
        reason = marker.read_text(encoding="utf-8", errors="replace").strip() or "no reason given"
        raise TorchcalliError(
            f"{run_dir} is an incomplete run ({reason}): run scripts/optimize.py again"
        )


# --------------------------------------------------------------------------- trajectory files


def _strokes_from_json(path: Path) -> tuple[list[Tensor], Schedule | None]:
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("strokes"), list):
        raise TorchcalliError(f'{path} must hold {{"strokes": [[[x, y, z], ...], ...]}} in mm')
    if not data["strokes"]:
        raise TorchcalliError(f"{path} holds no stroke: 'strokes' is empty")
    strokes = []
    for s, stroke in enumerate(data["strokes"]):
        ok = isinstance(stroke, list) and all(
            isinstance(p, list)
            and len(p) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
            for p in stroke
        )
        if not ok or not stroke:
            raise TorchcalliError(f"{path}: stroke {s} must be a list of [x, y, z] points in mm")
        strokes.append(torch.tensor(stroke, dtype=torch.float32))
    schedule = saved_schedule(data)
    return strokes, schedule


def _strokes_from_pt(path: Path):
    data = load_torch(path)
    schedule = None
    if isinstance(data, dict):
        if "trajectory" not in data:
            raise TorchcalliError(f"{path} holds a dict without the key 'trajectory'")
        schedule = saved_schedule(data)  # a Result file's
        data = data["trajectory"]
    if isinstance(data, Tensor):
        return data, schedule
    if isinstance(data, (list, tuple)) and data:
        for s, stroke in enumerate(data, 1):
            if not isinstance(stroke, Tensor):
                raise TorchcalliError(
                    f"{path}: stroke {s} must be an (M, 3) tensor, got {type(stroke).__name__}"
                )
        return list(data), schedule
    raise TorchcalliError(
        f"{path} must hold a (S, M, 3) tensor, a list of (M_s, 3) tensors or a dict with "
        f"'trajectory', got {type(data).__name__}"
    )


def load_trajectory(path: str | os.PathLike):
    """Strokes from a .json or .pt file, and the file's writing schedule if it has one.

    The JSON form is ``{"strokes": [[[x, y, z], ...], ...]}`` in mm (a run's
    ``trajectory.json``); a .pt file holds a (S, M, 3) tensor, a list of (M_s, 3)
    tensors or a dict with ``trajectory`` (a run's ``result.pt``). A file of a run
    marked ``INCOMPLETE`` is refused.

    Returns:
        A (S, M, 3) tensor or a list of (M_s, 3) tensors, and a Schedule or None.
    """
    path = Path(path)
    if not path.is_file():
        raise TorchcalliError(f"trajectory file not found: {path}")
    check_complete(path.parent)  # a run's result.pt or trajectory.json, left by a failed run
    if path.suffix.lower() == ".json":
        return _strokes_from_json(path)
    if path.suffix.lower() == ".pt":
        return _strokes_from_pt(path)
    raise TorchcalliError(f"trajectory file must end in .json or .pt, got {path.name}")
