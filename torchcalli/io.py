"""Atomic output: a file is written whole or not at all."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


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


def atomic_dir(path: str | os.PathLike, fill: Callable[[Path], None]) -> Path:
    """Write a whole folder: ``fill`` fills a temporary sibling, which then replaces ``path``.

    On any error the temporary folder is removed and ``path`` is left as it was.
    """
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        fill(tmp)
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


def load_torch(path: str | os.PathLike, map_location="cpu"):
    """A torch file's contents, loaded without running code from it (weights_only).

    A missing, corrupt or foreign file is a user error of one line. Torch's own
    advice for a failed safe load (load it unsafely) is wrong for a user's file and
    is not repeated.
    """
    import torch

    from torchcalli.errors import TorchcalliError

    path = Path(path)
    if not path.is_file():
        raise TorchcalliError(f"{path} does not exist")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt or foreign file
        text = str(exc)
        if "Weights only load failed" in text or "weights_only" in text:
            why = "it holds objects other than tensors and plain containers, or is damaged"
        else:
            why = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
        raise TorchcalliError(f"{path} is not a readable torch file: {why}") from None
