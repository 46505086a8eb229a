"""Character database: Make Me a Hanzi strokes and medians, in stroke order.

Sources, looked up in this order unless a ``source`` is named:

1. ``embedded``: a few dozen characters shipped in ``torchcalli/data/hanzi``,
   byte for byte as published in the npm package ``hanzi-writer-data@2.0.1``.
2. ``cache``: the full database (9,574 characters) unpacked by
   ``python -m torchcalli.chars fetch`` into ``$XDG_CACHE_HOME/torchcalli``.
3. A path: a folder of ``<char>.json`` files, or a Make Me a Hanzi
   ``graphics.txt`` (one JSON object per line with a ``character`` key).

Data: Make Me a Hanzi (Shaunak Kishore), derived from fonts by Arphic Technology,
under the Arphic Public License (``torchcalli/data/hanzi/ARPHICPL.TXT``).

Glyph units: a 1024 box, y up, top edge at y = 900 (see
:meth:`torchcalli.canvas.Canvas.glyph_to_mm`).
"""

from __future__ import annotations

import argparse
import functools
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from torchcalli.canvas import GLYPH_TOP, GLYPH_UNITS, Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite
from torchcalli.io import file_digest, parse_json, read_json

__all__ = [
    "Character",
    "Stroke",
    "parse_name",
    "parse_svg_path",
    "character_from_json",
    "embedded_characters",
    "load_character",
    "cache_dir",
    "fetch",
]

EMBEDDED_DIR = Path(__file__).resolve().parent / "data" / "hanzi"
NPM_PACKAGE = "hanzi-writer-data@2.0.1"
NPM_SHA1 = "09ce12eb1c47d86aeb33313e622f17ba5cbac1ad"
FETCHED_NAME = "hanzi-writer-data-2.0.1"
FULL_COUNT = 9574
#: Line segments per quadratic / cubic Bezier when flattening outlines.
CURVE_SEGMENTS = 12
#: Largest |coordinate| of an outline or median, glyph units (the box is 1024 wide;
#: Make Me a Hanzi's lie within -124..1024).
GLYPH_LIMIT = 4096.0
#: Supersampling factor of the anti-aliased reference masks.
SUPERSAMPLE = 8

_FETCH_HINT = "run `python -m torchcalli.chars fetch` to get the full database (9,574 characters)"


# --------------------------------------------------------------------------- names


def parse_name(name: str | int) -> str:
    """A character given as itself (``思``), as ``U+601D`` or as hex (``601d``).

    Returns:
        The character as a one-character string.
    """
    if isinstance(name, int) and not isinstance(name, bool):
        # Hydra reads an unquoted ``char=4e00`` as a number; hex digits only is
        # what the user meant.
        name = str(name)
    if not isinstance(name, str) or not name.strip():
        raise TorchcalliError(f"character name must be a non-empty string, got {name!r}")
    text = name.strip()
    if len(text) == 1:  # the character itself, a lone letter or digit too (not hex)
        if not text.isprintable():
            raise TorchcalliError(f"character name {name!r} is not a printable character")
        return text
    m = re.fullmatch(r"(?:[Uu]\+|0[xX])?([0-9A-Fa-f]{4,6})", text)
    if m is None:
        raise TorchcalliError(
            f"cannot read character name {name!r}: give the character itself (思), "
            "U+601D or hex 601d (4 to 6 digits)"
        )
    code = int(m.group(1), 16)
    if code > 0x10FFFF or 0xD800 <= code <= 0xDFFF:
        raise TorchcalliError(f"character name {name!r} is not a valid Unicode code point")
    if not chr(code).isprintable():
        raise TorchcalliError(f"character name {name!r} is not a printable character")
    return chr(code)


# --------------------------------------------------------------------------- SVG

_TOKEN = re.compile(r"[A-Za-z]|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_ARITY = {"M": 2, "L": 2, "Q": 4, "C": 6, "Z": 0}


def _bezier(points: np.ndarray, segments: int) -> np.ndarray:
    """Points of a Bezier curve (control points (K, 2)) at ``segments`` steps, start excluded."""
    t = np.linspace(0.0, 1.0, segments + 1)[1:, None]
    if len(points) == 3:
        p0, p1, p2 = points
        return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2
    p0, p1, p2, p3 = points
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def parse_svg_path(path: str, where: str = "path") -> list[np.ndarray]:
    """Flatten an SVG path of absolute ``M L Q C Z`` commands into polygons.

    Args:
        path: the SVG ``d`` string, glyph units.
        where: names the path in error messages (character and stroke).
    Returns:
        One (K, 2) float64 polygon per subpath, glyph units.
    """
    tokens = _TOKEN.findall(path)
    if "".join(tokens).replace(" ", "") != re.sub(r"[\s,]", "", path):
        bad = re.sub(r"[\s,]", "", _TOKEN.sub("", path))[:10]
        raise TorchcalliError(f"{where}: cannot read SVG path near {bad!r}")
    polygons: list[np.ndarray] = []
    current: list[np.ndarray] = []
    pen = None
    i = 0
    while i < len(tokens):
        cmd = tokens[i]
        if cmd not in _ARITY:
            kind = "command" if cmd.isalpha() else "number without a command"
            raise TorchcalliError(
                f"{where}: unsupported SVG path {kind} {cmd!r} (only absolute M L Q C Z)"
            )
        n = _ARITY[cmd]
        args = tokens[i + 1 : i + 1 + n]
        if len(args) < n or any(a.isalpha() for a in args):
            raise TorchcalliError(f"{where}: SVG command {cmd} needs {n} numbers")
        xy = np.asarray(args, dtype=np.float64).reshape(-1, 2) if n else None
        if xy is not None and not (np.abs(xy) <= GLYPH_LIMIT).all():  # also inf and NaN
            bad = xy[~(np.abs(xy) <= GLYPH_LIMIT)][0]
            raise TorchcalliError(
                f"{where}: SVG coordinate {bad:g} is outside the glyph box "
                f"(|x|, |y| <= {GLYPH_LIMIT:g} glyph units; the box is 1024)"
            )
        i += 1 + n
        if cmd == "M":
            if len(current) > 1:
                polygons.append(np.vstack(current))
            current, pen = [xy], xy[0]
            continue
        if pen is None:
            raise TorchcalliError(f"{where}: SVG path must start with M, not {cmd}")
        if cmd == "L":
            current.append(xy)
            pen = xy[0]
        elif cmd in "QC":
            current.append(_bezier(np.vstack([pen[None], xy]), CURVE_SEGMENTS))
            pen = xy[-1]
        else:  # Z
            if len(current) > 1:
                polygons.append(np.vstack(current))
            current, pen = [], None
    if len(current) > 1:
        polygons.append(np.vstack(current))
    if not polygons:
        raise TorchcalliError(f"{where}: SVG path has no outline")
    return polygons


# --------------------------------------------------------------------------- data model


@dataclass(frozen=True, eq=False)
class Stroke:
    """One stroke in glyph units.

    Attributes:
        outline: polygons of the flattened SVG outline, each (K, 2).
        median: (P, 2) the stroke's skeleton polyline, in writing direction.
    """

    outline: tuple[np.ndarray, ...]
    median: np.ndarray


@dataclass(frozen=True, eq=False)
class Character:
    """A character: its strokes in the published stroke order."""

    char: str
    strokes: tuple[Stroke, ...]
    source: str

    @property
    def codepoint(self) -> str:
        """``U+601D`` style name."""
        return f"U+{ord(self.char):04X}"

    def __len__(self) -> int:
        return len(self.strokes)

    def medians_mm(self, canvas: Canvas | None = None) -> list[Tensor]:
        """Median polylines in paper-frame mm, stroke order: a list of (P, 2) float64."""
        canvas = canvas or Canvas()
        return [
            canvas.glyph_to_mm(torch.as_tensor(s.median, dtype=torch.float64)) for s in self.strokes
        ]

    def stroke_masks(self, canvas: Canvas | None = None) -> Tensor:
        """Anti-aliased reference image of every stroke.

        Returns:
            (S, H, W) float32 in [0, 1], ink = 1.
        """
        canvas = canvas or Canvas()
        return torch.from_numpy(_render_masks(self, canvas.size_mm, canvas.pixels).copy())

    def mask(self, canvas: Canvas | None = None) -> Tensor:
        """Anti-aliased image of the whole character, (H, W) float32 in [0, 1]."""
        return composite(self.stroke_masks(canvas))


@functools.lru_cache(maxsize=64)
def _render_masks(character: Character, size_mm: float, pixels: int) -> np.ndarray:
    # Each stroke is filled at SUPERSAMPLE x resolution inside its bounding box and
    # area-averaged down: the anti-aliased value of a pixel is its ink coverage.
    # cv2.fillPoly also fills the subpixels its edges touch, an outward bias of
    # about half a subpixel (1/16 px at SUPERSAMPLE = 8), which tests bound.
    ss, shift = SUPERSAMPLE, 8
    px_per_glyph = pixels / GLYPH_UNITS
    out = np.zeros((len(character.strokes), pixels, pixels), dtype=np.float32)
    for s, stroke in enumerate(character.strokes):
        uv = [
            np.stack([p[:, 0] * px_per_glyph, (GLYPH_TOP - p[:, 1]) * px_per_glyph], -1)
            for p in stroke.outline
        ]
        allp = np.vstack(uv)
        u0, v0 = np.clip(np.floor(allp.min(0)).astype(int) - 1, 0, pixels)
        u1, v1 = np.clip(np.ceil(allp.max(0)).astype(int) + 1, 0, pixels)
        if u1 <= u0 or v1 <= v0:
            continue
        big = np.zeros(((v1 - v0) * ss, (u1 - u0) * ss), dtype=np.uint8)
        # cv2 puts integer coordinates at pixel centres; our pixel i covers [i, i+1).
        polys = [np.round(((q - (u0, v0)) * ss - 0.5) * (1 << shift)).astype(np.int32) for q in uv]
        cv2.fillPoly(big, polys, 255, lineType=cv2.LINE_8, shift=shift)
        small = cv2.resize(big, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
        out[s, v0:v1, u0:u1] = small.astype(np.float32) / 255.0
    out.flags.writeable = False
    return out


def character_from_json(char: str, data: object, where: str) -> Character:
    """A :class:`Character` from one Make Me a Hanzi record (``strokes``, ``medians``);
    ``where`` names the record in the one-line error a malformed one gets."""
    if not isinstance(data, dict) or "strokes" not in data or "medians" not in data:
        raise TorchcalliError(f"{where}: not a character record (needs 'strokes' and 'medians')")
    paths, medians = data["strokes"], data["medians"]
    if not isinstance(paths, list) or not isinstance(medians, list) or not paths:
        raise TorchcalliError(f"{where}: 'strokes' and 'medians' must be non-empty lists")
    if len(paths) != len(medians):
        raise TorchcalliError(f"{where}: {len(paths)} stroke outlines but {len(medians)} medians")
    strokes = []
    for i, (path, median) in enumerate(zip(paths, medians, strict=True)):
        at = f"{where}, stroke {i + 1}"
        if not isinstance(path, str):
            raise TorchcalliError(f"{at}: outline must be an SVG path string")
        try:
            med = np.asarray(median, dtype=np.float64)
        except (TypeError, ValueError):
            raise TorchcalliError(f"{at}: median must be a list of [x, y] points") from None
        if med.ndim != 2 or med.shape[1] != 2 or len(med) < 2 or not np.isfinite(med).all():
            raise TorchcalliError(f"{at}: median must be at least two finite [x, y] points")
        if not (np.abs(med) <= GLYPH_LIMIT).all():
            raise TorchcalliError(
                f"{at}: median point outside the glyph box "
                f"(|x|, |y| <= {GLYPH_LIMIT:g} glyph units)"
            )
        strokes.append(Stroke(outline=tuple(parse_svg_path(path, at)), median=med))
    return Character(char=char, strokes=tuple(strokes), source=where)


# --------------------------------------------------------------------------- sources


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/torchcalli`` (default ``~/.cache/torchcalli``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "torchcalli"


def embedded_characters() -> list[str]:
    """The characters shipped with the package, sorted by code point."""
    return sorted(p.stem for p in EMBEDDED_DIR.glob("*.json"))


def _read_json_file(path: Path, char: str) -> Character:
    return character_from_json(char, read_json(path, "corrupt character file"), str(path))


@functools.lru_cache(maxsize=4)
def _graphics_index(path: str, mtime: float) -> dict[str, tuple[int, str]]:
    index = {}
    with open(path, encoding="utf-8-sig") as fh:  # a byte order mark is skipped
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                record = parse_json(line, f"{path}:{lineno}")
                index[record["character"]] = (lineno, line)
            except (TorchcalliError, KeyError, TypeError):
                raise TorchcalliError(
                    f"{path}:{lineno}: corrupt graphics.txt line (one JSON object with "
                    "'character', 'strokes', 'medians' per line)"
                ) from None
    return index


def _from_path(char: str, source: Path) -> Character | None:
    if source.is_dir():
        f = source / f"{char}.json"
        return _read_json_file(f, char) if f.is_file() else None
    if source.is_file():
        index = _graphics_index(str(source), source.stat().st_mtime)
        if char not in index:
            return None
        lineno, line = index[char]
        where = f"{source}:{lineno}"
        return character_from_json(char, parse_json(line, where), where)
    raise TorchcalliError(f"character data source {source} does not exist")


def load_character(name: str | int, source: str | os.PathLike | None = None) -> Character:
    """Load a character's strokes in stroke order.

    Args:
        name: the character (``思``), ``U+601D`` or hex ``601d``.
        source: ``None``/``"auto"`` (embedded, then the fetched cache),
            ``"embedded"``, ``"cache"``, or a path to a folder of ``<char>.json``
            files or to a Make Me a Hanzi ``graphics.txt``.
    Returns:
        The :class:`Character`.
    Raises:
        TorchcalliError: the character is in none of the sources, or its data is corrupt.
    """
    char = parse_name(name)
    src = "auto" if source is None else str(source)
    if src in ("auto", "embedded", "cache"):
        dirs = {"embedded": [EMBEDDED_DIR], "cache": [cache_dir() / FETCHED_NAME]}
        search = dirs.get(src, dirs["embedded"] + dirs["cache"])
        for folder in search:
            if folder.is_dir():
                found = _from_path(char, folder)
                if found is not None:
                    return found
        where = {"auto": "the embedded set or the fetched database"}.get(src, f"the {src} database")
        fetched = cache_dir() / FETCHED_NAME
        if not fetched.is_dir():
            hint = _FETCH_HINT
        elif src == "embedded" and _from_path(char, fetched) is not None:
            hint = "it is in the fetched database: leave data.source at auto"
        else:
            hint = "it is not among the 9,574 characters of Make Me a Hanzi"
        raise TorchcalliError(f"character {char} (U+{ord(char):04X}) is not in {where}: {hint}")
    found = _from_path(char, Path(src).expanduser())
    if found is None:
        raise TorchcalliError(f"character {char} (U+{ord(char):04X}) is not in {src}")
    return found


# --------------------------------------------------------------------------- fetch


def fetch(
    tarball: str | os.PathLike | None = None,
    *,
    sha1: str = NPM_SHA1,
    target: str | os.PathLike | None = None,
) -> Path:
    """Get the full database with ``npm pack``, check it, unpack it atomically.

    Args:
        tarball: an already downloaded ``hanzi-writer-data-2.0.1.tgz``; by default
            ``npm pack hanzi-writer-data@2.0.1`` downloads it.
        sha1: the expected SHA-1 of the tarball.
        target: the cache folder (default :func:`cache_dir`).
    Returns:
        The folder of ``<char>.json`` files.
    """
    root = Path(target) if target is not None else cache_dir()
    final = root / FETCHED_NAME
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root, prefix=".fetch-") as tmp:
        tmp = Path(tmp)
        if tarball is None:
            npm = shutil.which("npm")
            if npm is None:
                raise TorchcalliError("npm not found: install Node.js and npm to fetch the data")
            done = subprocess.run(
                [npm, "pack", NPM_PACKAGE, "--silent"], cwd=tmp, capture_output=True, text=True
            )
            if done.returncode != 0:
                msg = (done.stderr.strip().splitlines() or ["no output"])[-1]
                raise TorchcalliError(f"npm pack {NPM_PACKAGE} failed: {msg}")
            tgz = next(tmp.glob("*.tgz"), None)
            if tgz is None:
                raise TorchcalliError(f"npm pack {NPM_PACKAGE} wrote no tarball")
        else:
            tgz = Path(tarball)
            if not tgz.is_file():
                raise TorchcalliError(f"tarball {tgz} does not exist")
        got = file_digest(tgz, "sha1")
        if got != sha1:
            raise TorchcalliError(f"{tgz.name}: sha1 {got} does not match the expected {sha1}")
        unpack = tmp / FETCHED_NAME
        unpack.mkdir()
        count = 0
        with tarfile.open(tgz, "r:gz") as tar:
            for member in tar.getmembers():
                name = member.name.removeprefix("package/")
                if not member.isfile() or "/" in name:
                    continue
                if not (name.endswith(".json") or name == "ARPHICPL.TXT"):
                    continue
                if name == "package.json":
                    continue
                (unpack / name).write_bytes(tar.extractfile(member).read())
                count += name.endswith(".json")
        if count == 0:
            raise TorchcalliError(f"{tgz.name}: no character files inside")
        if final.exists():
            old = tmp / "old"
            os.replace(final, old)
        os.replace(unpack, final)
    return final


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchcalli.chars", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fetch", help="download the full database into the user cache")
    f.add_argument("--tarball", help="use this hanzi-writer-data-2.0.1.tgz instead of npm pack")
    sub.add_parser("list", help="list the embedded characters")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "fetch":
            path = fetch(args.tarball)
            n = sum(1 for _ in path.glob("*.json"))
            print(f"{n} characters in {path}")
        else:
            print("".join(embedded_characters()))
    except TorchcalliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
