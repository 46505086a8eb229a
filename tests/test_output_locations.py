"""Nothing a user types deletes their files: output folders are checked before any work."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, unsolved_run
from torchcalli.cli import user_errors
from torchcalli.errors import TorchcalliError
from torchcalli.io import (
    OUTPUT_MARKER,
    atomic_dir,
    check_name,
    check_output_dir,
    check_run_dir,
    start_run_dir,
)


def tree(root: Path) -> dict[str, str]:
    """Every path under ``root`` with the hash of its content (folders: 'dir')."""
    out = {}
    for path in sorted(root.rglob("*")):
        key = str(path.relative_to(root))
        out[key] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def script(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(REPO / "scripts" / name), *args]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


def refused(done: subprocess.CompletedProcess, needle: str) -> None:
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], done.stderr


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """A folder with a run of 二, a fake scan of it and a second run beside it."""
    root = tmp_path_factory.mktemp("world")
    run = unsolved_run(root / "r2", "二", 64)
    unsolved_run(root / "other_run", "三", 64)
    (root / "scan.png").write_bytes((run / "optimized.png").read_bytes())
    (root / "notes.txt").write_text("the user's own file\n")
    scan = root / "other_run" / "twin" / "scan"
    scan.mkdir(parents=True)
    (scan / OUTPUT_MARKER).write_text("twin\n")
    (scan / "observed.png").write_bytes(b"a scan")
    return root


# ---------------------------------------------------------------------------- the checks


def test_check_output_dir_refuses_what_is_not_its_own(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "thesis.tex").write_text("x")
    (tmp_path / "empty").mkdir()
    cases = {
        tmp_path: "current directory",
        tmp_path.parent: "current directory",
        tmp_path / "a_file": "is a file",
        tmp_path / "a_file" / "sub": "lies under the file",
        tmp_path / "theirs": "files that are not an earlier output",
    }
    for path, needle in cases.items():
        with pytest.raises(TorchcalliError, match=needle):
            check_output_dir(path, "diagnosis", "out_dir")
    assert check_output_dir(tmp_path / "new" / "deeper", "diagnosis") == tmp_path / "new" / "deeper"
    assert check_output_dir(tmp_path / "empty", "diagnosis") == tmp_path / "empty"


def test_atomic_dir_replaces_only_its_own_kind(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    atomic_dir(out, lambda tmp: (tmp / "a.txt").write_text("1"), "twin")
    assert (out / OUTPUT_MARKER).read_text().strip() == "twin"
    atomic_dir(out, lambda tmp: (tmp / "b.txt").write_text("2"), "twin")  # its own: replaced
    assert sorted(p.name for p in out.iterdir()) == [OUTPUT_MARKER, "b.txt"]
    with pytest.raises(TorchcalliError, match="holds a twin output"):
        atomic_dir(out, lambda tmp: None, "diagnosis")
    assert sorted(p.name for p in out.iterdir()) == [OUTPUT_MARKER, "b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary left


@pytest.mark.parametrize("name", ["", ".", "..", "../../other_run", "/tmp/x", "a/b", "a\\b", "é"])
def test_names_from_settings_are_names(name):
    with pytest.raises(TorchcalliError, match=r"twin.name=.* is not a plain name"):
        check_name(name, "twin.name")


def test_plain_names_pass():
    assert check_name("realistic", "twin.name") == "realistic"
    assert check_name("my-preset_2.v1", "twin.name") == "my-preset_2.v1"


def test_a_new_run_removes_the_earlier_runs_outputs_and_keeps_the_users(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    (run / "twin" / "scan").mkdir(parents=True)
    (run / "twin" / "scan" / "observed.png").write_bytes(b"old scan")
    (run / "result.pt").write_bytes(b"old result")
    (run / "my_scan.png").write_bytes(b"the user's")
    (run / ".hydra").mkdir()
    start_run_dir(run)
    assert sorted(p.name for p in run.iterdir()) == [".hydra", OUTPUT_MARKER, "my_scan.png"]
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "thesis.tex").write_text("x")
    with pytest.raises(TorchcalliError, match="hydra.run.dir=.*not an earlier output"):
        check_run_dir(theirs)


def test_ctrl_c_prints_a_reason(capsys):
    """An interrupt without a message still says what happened (it printed 'error: ')."""

    @user_errors
    def job():
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as stop:
        job()
    assert stop.value.code == 130
    assert capsys.readouterr().err.strip() == "error: interrupted (Ctrl-C)"


# ---------------------------------------------------------------------------- the scripts


@pytest.mark.parametrize(
    "out_dir, needle",
    [
        ("r2", "holds a run output"),  # the run directory
        (".", "current directory"),
        ("notes.txt", "is a file"),
        ("notes.txt/diagnosis", "lies under the file"),
        ("other_run/twin/scan", "holds a twin output"),  # another tool's output
    ],
)
def test_diagnose_out_dir_never_replaces_user_files(world, out_dir, needle):
    before = tree(world)
    done = script("diagnose.py", "run_dir=r2", "observed=scan.png", f"out_dir={out_dir}", cwd=world)
    refused(done, needle)
    assert tree(world) == before


def test_diagnose_refuses_a_run_that_carries_the_brush(tmp_path):
    """A run dipped once (schedule.dip_every=0): one line naming the setting, nothing written."""
    run = unsolved_run(tmp_path / "once", "二", 64, "schedule.dip_every=0")
    (tmp_path / "scan.png").write_bytes((run / "optimized.png").read_bytes())
    before = tree(tmp_path)
    done = script("diagnose.py", "run_dir=once", "observed=scan.png", cwd=tmp_path)
    refused(done, "schedule.dip_every=1")
    assert "stroke 2 carries" in done.stderr and "Traceback" not in done.stderr
    assert tree(tmp_path) == before


@pytest.mark.parametrize(
    "name", ["../../other_run", "../..", "", "..", "/tmp/torchcalli-elsewhere", "a/b"]
)
def test_write_twin_name_is_never_a_path(world, name):
    before = tree(world)
    done = script("write_twin.py", "run_dir=r2", "twin=ideal", f"twin.name={name}", cwd=world)
    refused(done, "twin.name=")
    assert tree(world) == before
    assert not Path("/tmp/torchcalli-elsewhere").exists()


def test_optimize_refuses_a_run_dir_of_other_files(world):
    before = tree(world)
    done = script("optimize.py", "char=二", "hydra.run.dir=.", cwd=world)
    refused(done, "current directory")
    (world / "project").mkdir(exist_ok=True)
    (world / "project" / "main.c").write_text("int main;\n")
    before = tree(world)
    done = script("optimize.py", "char=二", "hydra.run.dir=project", cwd=world)
    refused(done, "not an earlier output")
    assert tree(world) == before


def test_rerun_into_a_run_dir_drops_the_earlier_characters_twin(tmp_path):
    run = unsolved_run(tmp_path / "run", "二", 64)
    (run / "twin" / "scan").mkdir(parents=True)
    (run / "twin" / "scan" / "observed.png").write_bytes(b"an earlier scan")
    (run / "strokes" / "09_reference.png").write_bytes(b"a stroke this run does not have")
    (run / "my_notes.txt").write_text("kept")
    unsolved_run(run, "三", 64)
    assert not (run / "twin").exists()
    assert not (run / "strokes" / "09_reference.png").exists()
    assert (run / "my_notes.txt").read_text() == "kept"
    assert len(list((run / "strokes").glob("*_reference.png"))) == 3  # 三's strokes
