"""Command-line forms of ``scripts/optimize.py`` and its user errors."""

from __future__ import annotations

import gc
import json
import os
import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO
from torchcalli.chars import EMBEDDED_DIR
from torchcalli.cli import quote_overrides, run_hydra


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["char=思"], ["char='思'"]),
        (["char='思'"], ["char='思'"]),
        (['char="思"'], ['char="思"']),
        (["char=U+601D"], ["char='U+601D'"]),
        (["char=4e00"], ["char='4e00'"]),
        (["-m", "char=思,我,空"], ["-m", "char='思','我','空'"]),
        (["char='思',我"], ["char='思','我'"]),
        (["+char=思", "canvas.pixels=64"], ["+char='思'", "canvas.pixels=64"]),
        (["seed=3", "chars=x"], ["seed=3", "chars=x"]),
        # non-ASCII text in any key; choice() of characters becomes the plain sweep
        (["data.source=/数据/g.txt"], ["data.source='/数据/g.txt'"]),
        (["out=/tmp/it's/数"], ['out="/tmp/it\'s/数"']),
        (["x=[思,a]", "y=choice(1,2)"], ["x=['思',a]", "y=choice(1,2)"]),
        (["-m", "char=choice(思,我)"], ["-m", "char='思','我'"]),
        (["-m", "char=choice('思','我')"], ["-m", "char='思','我'"]),
    ],
)
def test_quote_overrides(argv, expected):
    assert quote_overrides(argv) == expected


def run_optimize(tmp_path, *args):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, str(REPO / "scripts" / "optimize.py"), *args]
    cmd += [f"hydra.run.dir={tmp_path}/run", f"hydra.sweep.dir={tmp_path}/multi"]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)


def metrics(path):
    return json.loads((path / "metrics.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("form", ["char=思", "char='思'", 'char="思"', "char=U+601D", "char=601d"])
def test_character_forms(tmp_path, form):
    done = run_optimize(tmp_path, form, *FAST)
    assert done.returncode == 0, done.stderr
    assert metrics(tmp_path / "run")["char"] == "思"


def test_multirun(tmp_path):
    done = run_optimize(tmp_path, "-m", "char=思,我", *FAST)
    assert done.returncode == 0, done.stderr
    got = sorted(metrics(tmp_path / "multi" / str(i))["char"] for i in range(2))
    assert got == sorted("思我")


@pytest.mark.parametrize(
    "args, needle",
    [
        (["char=鬱"], "python -m torchcalli.chars fetch"),
        (["char=xyz"], "cannot read character name"),
        (["char=A"], "character A (U+0041) is not in"),  # the letter, not U+000A
        (["char=1"], "character 1 (U+0031) is not in"),
        (["+optimize.sampels=10"], "unknown setting optimize.sampels: optimize has"),
        (["+foo=1"], "unknown setting foo: the top level has"),
        (["canvas.pixels=0"], "canvas.pixels = 0 is out of range: use [8, 4096] px"),
        (["canvas.eval_pixels=0"], "canvas.eval_pixels = 0 is out of range: use [8, 4096]"),
        (["canvas.size_mm=-3"], "canvas.size_mm = -3.0 is out of range: use [1, 1000] mm"),
        (["device=cuda:7"], "device 'cuda:7' is not available"),
        (["data.source=/nonexistent/graphics.txt"], "does not exist"),
    ],
)
def test_user_errors_exit_2_with_one_line(tmp_path, args, needle):
    done = run_optimize(tmp_path, *args, *FAST)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()


def test_mistyped_key_fails_at_once(tmp_path):
    done = run_optimize(tmp_path, "canvas.pixel=64", *FAST)
    assert done.returncode != 0
    assert "pixel" in done.stderr and not (tmp_path / "run" / "metrics.json").exists()
    done = run_optimize(tmp_path, "canvas.pixels=many", *FAST)
    assert done.returncode != 0 and "pixels" in done.stderr


@pytest.mark.parametrize(
    "arg, needle",
    [
        ("canvas.pixels=many", "canvas.pixels=many: Value 'many' of type 'str' could not be"),
        ("optimize.samples=[1", "cannot parse the overrides: no viable alternative"),
        ("hydra.run.dir={file}", "is a file, not a folder"),
    ],
)
def test_hydra_errors_exit_2_with_one_line(tmp_path, arg, needle):
    """Hydra's own errors (a value of the wrong type, a bad override, a run folder that
    is a file) are one line and exit 2, as the project's are."""
    (tmp_path / "a_file").write_text("")
    cmd = [sys.executable, str(REPO / "scripts" / "optimize.py"), "char=思", *FAST]
    cmd.append(arg.format(file=tmp_path / "a_file"))
    if "hydra.run.dir" not in arg:
        cmd.append(f"hydra.run.dir={tmp_path}/run")
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and needle in lines[0], done.stderr


def test_non_ascii_values_in_any_key(tmp_path):
    """A path with Chinese in it is taken unquoted, as ``char`` is, and so is a sweep."""
    data = tmp_path / "数据"
    data.mkdir()
    shutil.copy(EMBEDDED_DIR / "思.json", data / "思.json")
    shutil.copy(EMBEDDED_DIR / "我.json", data / "我.json")
    done = run_optimize(tmp_path, "char=思", f"data.source={data}", *FAST)
    assert done.returncode == 0, done.stderr
    done = run_optimize(tmp_path, "-m", "char=choice(思,我)", f"data.source={data}", *FAST)
    assert done.returncode == 0, done.stderr
    got = sorted(metrics(tmp_path / "multi" / str(i))["char"] for i in range(2))
    assert got == sorted("思我")


#: Overrides that keep the command-line tests quick (no optimisation).
FAST: tuple[str, ...] = ("optimize.enabled=false", "tensorboard=false")


def test_optimize_loads_no_module_it_does_not_use(tmp_path):
    # pytorch_kinematics (it loads matplotlib) came with the twin's schema, and sympy
    # with the first torch.broadcast_shapes: 1.6 s of the 12 s of optimize.py char=思
    # on a 2-core CPU. Only the robot and the twin's arm build a kinematic chain.
    args = ["char=一", "canvas.pixels=32", "canvas.eval_pixels=32", "optimize.orders=[3]"]
    args += ["solver.max_iters=2", "tensorboard=false", f"hydra.run.dir={tmp_path}/run"]
    probe = (
        "import runpy, sys\n"
        f"sys.argv = [{str(REPO / 'scripts' / 'optimize.py')!r}, *{args!r}]\n"
        "try:\n"
        "    runpy.run_path(sys.argv[0], run_name='__main__')\n"
        "finally:\n"
        "    heavy = ('pytorch_kinematics', 'matplotlib', 'sympy')\n"
        "    print('LOADED', *(name for name in heavy if name in sys.modules))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "run" / "metrics.json").is_file()  # it did optimise
    assert done.stdout.splitlines()[-1] == "LOADED", done.stdout


def test_run_hydra_freezes_what_was_imported(monkeypatch):
    """The job starts with torch's objects out of the garbage collector's walks."""
    monkeypatch.setenv("HYDRA_FULL_ERROR", "0")  # run_hydra sets it
    frozen = []
    try:
        run_hydra(lambda: frozen.append(gc.get_freeze_count()))
    finally:
        gc.unfreeze()
    assert frozen and frozen[0] > 50_000, frozen  # torch alone leaves ~200k objects
