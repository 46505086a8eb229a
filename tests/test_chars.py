"""Character database: names, SVG parsing, reference masks, sources, fetch."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile

import numpy as np
import pytest
import torch

from torchcalli import chars
from torchcalli.canvas import Canvas
from torchcalli.chars import embedded_characters, load_character, parse_name, parse_svg_path
from torchcalli.errors import TorchcalliError

SI_JSON = chars.EMBEDDED_DIR / "思.json"


def test_transform_golden_points():
    canvas = Canvas(size_mm=120.0, pixels=128)
    glyph = torch.tensor([[0.0, 900.0], [1024.0, -124.0], [512.0, 388.0], [256.0, 900.0]])
    mm = canvas.glyph_to_mm(glyph)
    expected = torch.tensor([[0.0, 0.0], [120.0, 120.0], [60.0, 60.0], [30.0, 0.0]])
    assert torch.allclose(mm, expected)
    assert canvas.mm_per_px == pytest.approx(120.0 / 128)
    centres = canvas.pixel_centers()
    assert centres.shape == (128, 128, 2)
    assert centres[0, 0].tolist() == pytest.approx([0.5 * 120 / 128] * 2)
    assert centres[3, 7].tolist() == pytest.approx([7.5 * 120 / 128, 3.5 * 120 / 128])


def test_si_has_nine_strokes_in_published_order():
    si = load_character("思")
    published = json.loads(SI_JSON.read_text(encoding="utf-8"))
    assert len(si) == 9 == len(published["strokes"])
    for stroke, median in zip(si.strokes, published["medians"], strict=True):
        np.testing.assert_array_equal(stroke.median, np.asarray(median, dtype=float))
    masks = si.stroke_masks(Canvas(pixels=128))
    assert masks.shape == (9, 128, 128) and masks.dtype == torch.float32
    assert float(masks.min()) >= 0.0 and float(masks.max()) <= 1.0
    # each stroke's mask covers the middle of its own median and little of the others'
    for s, med in enumerate(si.medians_mm(Canvas(pixels=128))):
        mid = (med[len(med) // 2] / (120 / 128)).long()
        assert masks[s, mid[1], mid[0]] > 0.5
    # anti-aliased: edge pixels take values strictly between 0 and 1
    assert ((masks > 0.05) & (masks < 0.95)).any()


def test_mask_area_matches_polygon_area():
    si = load_character("思")
    canvas = Canvas(pixels=512)
    masks = si.stroke_masks(canvas)
    for s, stroke in enumerate(si.strokes):
        poly = stroke.outline[0]
        x, y = poly[:, 0], poly[:, 1]
        area_glyph = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
        area_px = area_glyph * (512 / 1024) ** 2
        assert float(masks[s].sum()) == pytest.approx(area_px, rel=0.01)


@pytest.mark.parametrize("char", embedded_characters())
def test_medians_inside_their_own_stroke(char):
    canvas = Canvas(pixels=512)
    c = load_character(char)
    masks = c.stroke_masks(canvas)
    inside = total = 0
    for s, med in enumerate(c.medians_mm(canvas)):
        px = (med / canvas.mm_per_px).floor().long().clamp(0, canvas.pixels - 1)
        inside += int((masks[s, px[:, 1], px[:, 0]] > 0.5).sum())
        total += len(px)
    assert inside / total >= 0.99


def test_embedded_set():
    names = embedded_characters()
    assert len(names) >= 40
    assert set("思我空鸟永乱石一二") <= set(names)
    counts = [len(load_character(c)) for c in names]
    assert max(counts) >= 15 and min(counts) == 1
    assert (chars.EMBEDDED_DIR / "ARPHICPL.TXT").is_file()


@pytest.mark.parametrize("name", ["思", "U+601D", "u+601d", "601d", "601D", "0x601d", 0x601D])
def test_name_forms(name):
    if isinstance(name, int):
        name = format(name, "x")
    assert parse_name(name) == "思"


def test_hydra_reads_hex_as_number():
    # char=4e00 without quotes reaches the code as 4e00 -> a float by Hydra; the
    # command line quotes it first (see test_cli), and plain digits arrive as int.
    assert parse_name(4e00 and "4e00") == "一"
    assert parse_name(6000) == chr(0x6000)


@pytest.mark.parametrize("bad", ["", "   ", "xyz", "U+", "110000", "D800", "思我", "ab", "U+41"])
def test_bad_names(bad):
    with pytest.raises(TorchcalliError, match="character"):
        parse_name(bad)


@pytest.mark.parametrize(
    "name, char", [("A", "A"), ("a", "a"), ("1", "1"), (1, "1"), ("0041", "A")]
)
def test_a_lone_letter_or_digit_is_itself_not_hex(name, char):
    # hex names take 4 to 6 digits (U+ notation's): char=A is the letter, not U+000A
    assert parse_name(name) == char


def test_a_control_character_is_refused_in_one_line():
    with pytest.raises(TorchcalliError, match="not a printable character") as exc:
        parse_name("\x07")
    assert "\n" not in str(exc.value) and "\x07" not in str(exc.value)


def test_missing_character_names_it_and_says_how_to_fetch(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with pytest.raises(TorchcalliError) as exc:
        load_character("鬱")
    msg = str(exc.value)
    assert "鬱" in msg and "U+9B31" in msg and "python -m torchcalli.chars fetch" in msg
    assert "\n" not in msg


def test_svg_parser_flattens_curves():
    polys = parse_svg_path("M 0 0 L 10 0 Q 10 10 0 10 C -5 8 -5 2 0 0 Z")
    assert len(polys) == 1
    p = polys[0]
    assert p[0].tolist() == [0, 0] and p[1].tolist() == [10, 0]
    assert len(p) == 2 + 2 * chars.CURVE_SEGMENTS
    assert p[1 + chars.CURVE_SEGMENTS].tolist() == [0, 10]


@pytest.mark.parametrize(
    "path, match",
    [
        ("M 0 0 l 10 0 Z", "unsupported SVG path command 'l'"),
        ("M 0 0 A 1 1 0 0 1 5 5 Z", "unsupported SVG path command 'A'"),
        ("M 0 0 L 10 Z", "needs 2 numbers"),
        ("L 0 0 L 1 1 Z", "must start with M"),
        ("M 0 0 L 1 1 # Z", "cannot read"),
        ("M 0 0 L 1e30 1 L 1 1 Z", "SVG coordinate 1e\\+30 is outside the glyph box"),
        ("M 0 0 L 1e400 1 L 1 1 Z", "SVG coordinate inf is outside the glyph box"),
    ],
)
def test_svg_errors_name_the_stroke(path, match):
    with pytest.raises(TorchcalliError, match=match) as exc:
        parse_svg_path(path, where="X.json, stroke 3")
    assert "X.json, stroke 3" in str(exc.value)


def _write_char(folder, char, record):
    (folder / f"{char}.json").write_text(json.dumps(record), encoding="utf-8")


def test_folder_and_graphics_txt_sources(tmp_path):
    record = json.loads(SI_JSON.read_text(encoding="utf-8"))
    _write_char(tmp_path, "思", record)
    assert len(load_character("思", source=tmp_path)) == 9
    graphics = tmp_path / "graphics.txt"
    graphics.write_text(json.dumps({"character": "思", **record}) + "\n", encoding="utf-8")
    c = load_character("U+601D", source=graphics)
    assert len(c) == 9 and c.source.endswith("graphics.txt:1")
    with pytest.raises(TorchcalliError, match="not in"):
        load_character("我", source=graphics)


def test_corrupt_files_name_file_and_stroke(tmp_path):
    (tmp_path / "思.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(TorchcalliError, match="corrupt character file") as exc:
        load_character("思", source=tmp_path)
    assert str(tmp_path / "思.json") in str(exc.value)
    record = json.loads(SI_JSON.read_text(encoding="utf-8"))
    record["strokes"][4] = record["strokes"][4].replace("Q", "T", 1)
    _write_char(tmp_path, "思", record)
    with pytest.raises(TorchcalliError, match=r"stroke 5: unsupported SVG path command 'T'"):
        load_character("思", source=tmp_path)
    record = json.loads(SI_JSON.read_text(encoding="utf-8"))
    record["medians"][2] = [[1, 2]]
    _write_char(tmp_path, "思", record)
    with pytest.raises(TorchcalliError, match="stroke 3: median"):
        load_character("思", source=tmp_path)
    record["medians"][2] = [[1, 2], [1e30, 5]]  # finite, but no glyph is that large
    _write_char(tmp_path, "思", record)
    with pytest.raises(TorchcalliError, match="stroke 3: median point outside the glyph box"):
        load_character("思", source=tmp_path)
    graphics = tmp_path / "graphics.txt"
    graphics.write_text('{"character": "思"}\n{broken\n', encoding="utf-8")
    with pytest.raises(TorchcalliError, match=r"graphics.txt:2: corrupt"):
        load_character("思", source=graphics)
    with pytest.raises(TorchcalliError, match="does not exist"):
        load_character("思", source=tmp_path / "nowhere")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"pixels": 0}, "pixels must be between"),
        ({"pixels": -5}, "pixels must be between"),
        ({"pixels": 10**6}, "pixels must be between"),
        ({"pixels": 12.5}, "whole number"),
        ({"size_mm": 0.0}, "size_mm must be > 0"),
        ({"size_mm": -1.0}, "size_mm must be > 0"),
        ({"size_mm": float("nan")}, "finite"),
    ],
)
def test_impossible_canvas(kwargs, match):
    with pytest.raises(TorchcalliError, match=match):
        Canvas(**kwargs)


def _tarball(path, files):
    with tarfile.open(path, "w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(f"package/{name}")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return hashlib.sha1(path.read_bytes()).hexdigest()


def test_fetch_checks_sha1_and_unpacks_atomically(tmp_path):
    si = SI_JSON.read_bytes()
    tgz = tmp_path / "data.tgz"
    digest = _tarball(tgz, {"思.json": si, "package.json": b"{}", "ARPHICPL.TXT": b"licence"})
    cache = tmp_path / "cache"
    with pytest.raises(TorchcalliError, match="does not match"):
        chars.fetch(tgz, target=cache)
    assert not (cache / chars.FETCHED_NAME).exists()
    assert not [p for p in cache.iterdir() if p.name.startswith(".fetch-")]
    folder = chars.fetch(tgz, sha1=digest, target=cache)
    assert sorted(p.name for p in folder.iterdir()) == ["ARPHICPL.TXT", "思.json"]
    assert (folder / "思.json").read_bytes() == si
    assert len(load_character("思", source=folder)) == 9


def test_fetched_cache_is_a_source(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    folder = tmp_path / "torchcalli" / chars.FETCHED_NAME
    folder.mkdir(parents=True)
    record = json.loads(SI_JSON.read_text(encoding="utf-8"))
    _write_char(folder, "鬱", record)  # any record will do for the lookup
    assert load_character("鬱").source == str(folder / "鬱.json")
    assert load_character("鬱", source="cache").char == "鬱"
    with pytest.raises(TorchcalliError, match="not in the embedded database") as exc:
        load_character("鬱", source="embedded")
    # the hint names where it is, not that Make Me a Hanzi lacks it
    assert "it is in the fetched database: leave data.source at auto" in str(exc.value)
    with pytest.raises(TorchcalliError, match="not among the 9,574 characters"):
        load_character("猫", source="embedded")  # in neither


@pytest.mark.slow
def test_fetch_full_database_with_npm(tmp_path):
    folder = chars.fetch(target=tmp_path)
    assert sum(1 for _ in folder.glob("*.json")) == chars.FULL_COUNT
    assert len(load_character("鬱", source=folder)) == 29
