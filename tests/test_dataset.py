"""``scripts/dataset.py`` on a local Ray, and :class:`torchcalli.data.TrajectoryDataset`."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest
import torch
from safetensors.torch import load_file
from torch.utils.data import DataLoader

from tests.conftest import REPO
from torchcalli.chars import FETCHED_NAME, embedded_characters
from torchcalli.config import to_app_config
from torchcalli.data import TrajectoryDataset, collate
from torchcalli.data.build import (
    INDEX,
    LOCK,
    SETTINGS,
    optimize_batch,
    read_index,
    resolve_chars,
)
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import optimize_characters

CHARS = "一二三人中"
#: A short solve: the test is of the job, not of the optimiser.
SHORT = {"solver": {"max_iters": 3}, "optimize": {"orders": [3, 4]}}
ARGS = ["solver.max_iters=3", "optimize.orders=[3,4]", "batch_size=1", "shard_size=1"]


def job(out, *args, wait=True):
    cmd = [sys.executable, str(REPO / "scripts" / "dataset.py"), f"out={out}", *args]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if wait:
        return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    # its own process group, so that the kill reaches Ray's processes too
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True
    )


def rows_of(out):
    path = out / INDEX
    return [json.loads(x) for x in path.read_text().splitlines()] if path.is_file() else []


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """An uninterrupted run over CHARS."""
    out = tmp_path_factory.mktemp("whole")
    done = job(out, f"chars={CHARS}", *ARGS, "ray.num_cpus=2", "progress=false")
    assert done.returncode == 0, done.stderr
    return out


def tensors(out):
    got = {}
    for row in read_index(out):
        got |= load_file(str(out / row["shard"]))
    return got


def test_killed_and_resumed_equals_uninterrupted(tmp_path, whole):
    out = tmp_path / "ds"
    running = job(out, f"chars={CHARS}", *ARGS, "ray.num_cpus=1", wait=False)
    deadline = time.monotonic() + 300
    while len(rows_of(out)) < 2:
        assert running.poll() is None, running.stderr.read().decode()
        assert time.monotonic() < deadline, "no shard written"
        time.sleep(0.2)
    os.killpg(running.pid, signal.SIGKILL)
    running.wait()
    assert 2 <= len(rows_of(out)) < len(CHARS)
    done = job(out, f"chars={CHARS}", *ARGS, "ray.num_cpus=1", "progress=false")
    assert done.returncode == 0, done.stderr
    assert "already written" in done.stdout
    rows = rows_of(out)
    assert [r["char"] for r in rows] == list(CHARS)  # each once, in order
    keep = ("char", "strokes", "orders", "iou_128", "iou_512", "status", "shard")
    assert [{k: r[k] for k in keep} for r in rows] == [
        {k: r[k] for k in keep} for r in rows_of(whole)
    ]
    a, b = tensors(out), tensors(whole)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not list(out.glob(".*"))  # no temporary file left by the kill


def test_loader_returns_what_was_optimised(whole):
    cfg = to_app_config(SHORT)
    ds = TrajectoryDataset(whole)
    assert [ds[i]["char"] for i in range(len(ds))] == list(CHARS)
    threads = torch.get_num_threads()
    try:
        # one thread, as each task of the job runs (torchcalli.data.build): the sums
        # of two threads round differently on some CPUs (an AMD EPYC), and the
        # comparison is exact
        torch.set_num_threads(1)
        results = [optimize_characters([c], cfg)[0] for c in CHARS]
    finally:
        torch.set_num_threads(threads)
    for i, r in enumerate(results):  # batch_size=1: each character solved alone, as here
        item = ds[i]
        assert torch.equal(item["orders"], r.orders)
        assert torch.equal(item["trajectory"], r.trajectory)
        assert torch.equal(item["nodes"][..., : r.nodes.shape[-1]], r.nodes)
        assert torch.equal(item["masks"], (r.reference.clamp(0, 1) * 255).round() / 255)
        assert item["metrics"]["iou"] == r.metrics["iou"]  # what optimize_character gives
        assert item["metrics"]["strokes"] == r.metrics["strokes"]
        for s, (n, cut) in enumerate(zip(r.orders.tolist(), r.stroke_breaks(), strict=True)):
            assert item["node_mask"][s].sum() == (len(cut) - 1) * n + 1  # P N + 1 columns
            assert item["breaks"][s, : len(cut)].tolist() == list(cut)
    batch = next(iter(DataLoader(ds, batch_size=len(CHARS), collate_fn=collate)))
    strokes = [len(ds[i]["orders"]) for i in range(len(ds))]
    s = max(strokes)
    width = max(ds[i]["nodes"].shape[-1] for i in range(len(ds)))  # 9, more for pieces
    assert batch["nodes"].shape == (len(CHARS), s, 3, width)
    assert batch["node_mask"].shape == (len(CHARS), s, width)
    assert batch["breaks"].shape[:2] == (len(CHARS), s)
    assert batch["trajectory"].shape[:2] == (len(CHARS), s)
    assert batch["masks"].shape[:2] == (len(CHARS), s)
    assert batch["stroke_mask"].sum(1).tolist() == strokes
    assert batch["chars"] == list(CHARS)
    assert len(TrajectoryDataset(whole, min_strokes=3)) == sum(n >= 3 for n in strokes)
    assert len(TrajectoryDataset(whole, max_strokes=1)) == 1


def test_a_character_that_fails_is_recorded_and_the_others_go_on(tmp_path):
    """A character whose data cannot be read: its row says why, the batch is solved."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "一.json").write_text((REPO / "torchcalli/data/hanzi/一.json").read_text("utf-8"))
    (src / "二.json").write_text(
        '{"strokes": ["M 0 0 L 1e400 0 Z"], "medians": [[[0, 0], [1, 1]]]}'
    )
    cfg = to_app_config({**SHORT, "data": {"source": str(src)}})
    got = optimize_batch(["一", "二"], cfg)
    assert got[0]["row"]["status"] == "ok" and got[0]["tensors"]
    assert got[1]["row"]["status"] == "failed" and not got[1]["tensors"]
    assert "outside the glyph box" in got[1]["row"]["reason"]


def test_chars_forms(tmp_path, monkeypatch):
    """all (the fetched database), embedded, typed characters, a file of them."""
    import torchcalli.data.build as build

    fetched = tmp_path / FETCHED_NAME
    fetched.mkdir()
    for c in "一二":
        (fetched / f"{c}.json").write_text((REPO / f"torchcalli/data/hanzi/{c}.json").read_text())
    monkeypatch.setattr(build, "cache_dir", lambda: tmp_path)
    assert resolve_chars("all") == ["一", "二"]
    assert resolve_chars("embedded") == embedded_characters()
    assert resolve_chars("思 我思") == ["思", "我"]
    (tmp_path / "list.txt").write_text("我\n思\n", encoding="utf-8")
    assert resolve_chars(str(tmp_path / "list.txt")) == ["我", "思"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["chars=一鬱"], "鬱"),
        (["chars=一", "ray.address=127.0.0.1:1"], "does not answer"),
        (["chars=/nonexistent/chars.txt"], "does not exist"),
        (["chars=一", "batch_size=0"], "batch_size = 0 is out of range: use [1, 1024]"),
        (["char=思"], "unknown setting char (a setting of scripts/optimize.py: the characters"),
        (["robot.enabled=true"], "unknown setting robot: the top level has"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, needle):
    out = tmp_path / "ds"
    done = job(out, *args)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and needle in lines[0], done.stderr
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("")
    done = job(tmp_path / "f", "chars=一")
    assert done.returncode == 2 and "is a file" in done.stderr


def test_the_local_launcher_runs_a_sweep(tmp_path):
    """``hydra/launcher=local`` (joblib) runs the main job's multirun."""
    cmd = [sys.executable, str(REPO / "scripts" / "optimize.py"), "-m", "char=一,二"]
    cmd += ["hydra/launcher=local", "optimize.enabled=false", "tensorboard=false"]
    cmd += [f"hydra.sweep.dir={tmp_path}"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    chars = sorted(
        json.loads((tmp_path / str(i) / "metrics.json").read_text())["char"] for i in (0, 1)
    )
    assert chars == ["一", "二"]


def dead_pid() -> int:
    """The pid of a process that has ended."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    return gone.pid


@pytest.mark.parametrize("holder", ["alive", "other host"])
def test_a_job_on_an_out_another_job_holds_is_refused(tmp_path, holder):
    """Issue 31 case 3: two jobs on one out with other settings both ran, and the
    settings file said the one while the shards held the other's results."""
    out = tmp_path / "ds"
    out.mkdir()
    pid, host = (os.getpid(), socket.gethostname()) if holder == "alive" else (dead_pid(), "h2")
    (out / LOCK).write_text(f"{pid} {host}\n")
    done = job(out, "chars=二三", *ARGS, "progress=false")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert f"pid {pid} on {host}" in lines[0] and "in use" in lines[0]
    assert sorted(p.name for p in out.iterdir()) == [LOCK]  # nothing written, lock kept
    assert (out / LOCK).read_text() == f"{pid} {host}\n"


def test_a_stale_lock_is_taken_over_and_released(tmp_path, whole):
    """The lock of a job of this host that is gone is taken over; the job's lock goes
    with it, also when the job stops on an error."""
    out = tmp_path / "ds"
    out.mkdir()
    settings = json.loads((whole / SETTINGS).read_text())
    settings["solver"]["max_iters"] = 2
    (out / SETTINGS).write_text(json.dumps(settings))
    (out / LOCK).write_text(f"{dead_pid()} {socket.gethostname()}\n")
    done = job(out, f"chars={CHARS}", *ARGS, "progress=false")
    assert done.returncode == 2 and "other settings (solver)" in done.stderr, done.stderr
    assert "taking over the lock" in done.stdout
    assert sorted(p.name for p in out.iterdir()) == [SETTINGS]


def test_the_lock_goes_on_ctrl_c_and_the_folder_it_made(tmp_path):
    from torchcalli.data.build import _locked

    out = tmp_path / "new" / "ds"
    with pytest.raises(KeyboardInterrupt), _locked(out):
        assert (out / LOCK).read_text().split() == [str(os.getpid()), socket.gethostname()]
        raise KeyboardInterrupt
    assert not (tmp_path / "new").exists()


def test_settings_with_a_key_this_job_lacks_are_refused(tmp_path, whole):
    out = tmp_path / "ds"
    out.mkdir()
    settings = json.loads((whole / SETTINGS).read_text())
    (out / SETTINGS).write_text(json.dumps({**settings, "foo": 1}))
    done = job(out, f"chars={CHARS}", *ARGS, "progress=false")
    assert done.returncode == 2 and "other settings (foo)" in done.stderr, done.stderr


def test_a_damaged_shard_is_redone_on_resume_and_refused_by_the_loader(tmp_path, whole):
    """Issue 31 case 4: a truncated shard counted as written, and the loader then
    failed with safetensors' own error, naming no file."""
    out = tmp_path / "ds"
    shutil.copytree(whole, out)
    cut, flipped = out / "shard-00001.safetensors", out / "shard-00003.safetensors"
    cut.write_bytes(cut.read_bytes()[:-100])
    data = bytearray(flipped.read_bytes())
    data[-1] ^= 1  # in the tensors: safetensors itself cannot tell
    flipped.write_bytes(bytes(data))
    with pytest.raises(TorchcalliError, match="^" + re.escape(f"{cut} is damaged")) as err:
        TrajectoryDataset(out)
    assert "\n" not in str(err.value)
    with pytest.raises(TorchcalliError, match="^" + re.escape(f"{flipped} is damaged: its sha256")):
        TrajectoryDataset(out, where=lambda r: r["part"] == 3)
    done = job(out, f"chars={CHARS}", *ARGS, "ray.num_cpus=1", "progress=false")
    assert done.returncode == 0, done.stderr
    assert f"{cut} is damaged" in done.stdout and f"{flipped} is damaged" in done.stdout
    assert "(3 already written)" in done.stdout
    assert [r["char"] for r in rows_of(out)] == list(CHARS)
    a, b = tensors(out), tensors(whole)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert len(TrajectoryDataset(out)) == len(CHARS)


@pytest.mark.parametrize(
    "line, why",
    [
        ("no part", "no 'part'"),
        ("[1, 2]", "a JSON list, not an object"),
        ("../other/x.safetensors", "is not a file name"),
        ("/abs/x.safetensors", "is not a file name"),
    ],
)
def test_a_damaged_or_foreign_index_row_is_one_line_naming_it(tmp_path, whole, line, why):
    """Issue 31 case 11: rows of the wrong shape were a KeyError or an AttributeError in
    the resume and the loader, and the loader followed shards outside its folder."""
    out = tmp_path / "ds"
    shutil.copytree(whole, out)
    (tmp_path / "other").mkdir()
    shutil.copy(out / "shard-00001.safetensors", tmp_path / "other" / "x.safetensors")
    rows = rows_of(out)
    if line == "no part":
        del rows[1]["part"]
    elif line.endswith(".safetensors"):
        rows[1]["shard"] = line
    texts = [json.dumps(r, ensure_ascii=False) for r in rows]
    if line.startswith("["):
        texts[1] = line
    (out / INDEX).write_text("\n".join(texts) + "\n", encoding="utf-8")
    needle = f"{out / INDEX}:2 is not a row of this index ("
    with pytest.raises(TorchcalliError, match=re.escape(needle)) as err:
        TrajectoryDataset(out)
    assert why in str(err.value) and "\n" not in str(err.value)
    done = job(out, f"chars={CHARS}", *ARGS, "progress=false")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and needle in lines[0], done.stderr
