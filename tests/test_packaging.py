"""An installed package finds its configs and scripts: conf/ and scripts/ ship inside the
wheel beside each other, and every console command runs its script."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile

import pytest

from tests.conftest import REPO
from torchcalli.cli import COMMANDS

try:
    import tomllib
except ImportError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))


def test_every_package_and_command_is_listed():
    tool = _pyproject()["tool"]["setuptools"]
    found = {
        ".".join(p.parent.relative_to(REPO).parts)
        for p in (REPO / "torchcalli").rglob("__init__.py")
    }
    assert set(tool["packages"]) == found | {"torchcalli.scripts", "torchcalli.conf"}
    assert tool["package-dir"] == {"torchcalli.scripts": "scripts", "torchcalli.conf": "conf"}
    commands = _pyproject()["project"]["scripts"]
    assert set(commands) == set(COMMANDS)
    assert all(target == "torchcalli.cli:main" for target in commands.values())
    assert all((REPO / "scripts" / script).is_file() for script in COMMANDS.values())


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The wheel of a copy of the tree, installed into a folder of its own."""
    root = tmp_path_factory.mktemp("pkg")
    src = root / "src"
    for name in ("torchcalli", "scripts", "conf"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(root), str(src)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = root.glob("torchcalli-*.whl")
    site = root / "site"
    subprocess.run(
        [*pip, "install", "--no-deps", "--target", str(site), str(wheel)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return wheel, site


def test_the_wheel_holds_conf_and_scripts(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for conf in (REPO / "conf").rglob("*.yaml"):
        assert f"torchcalli/conf/{conf.relative_to(REPO / 'conf').as_posix()}" in names
    for script in COMMANDS.values():
        assert f"torchcalli/scripts/{script}" in names


def test_an_installed_command_composes_its_config(installed, tmp_path):
    """``torchcalli-optimize char=思 --cfg job`` from the installed package, away from the
    repository: the script and its conf/ come from the package."""
    _, site = installed
    env = dict(os.environ, PYTHONPATH=str(site))
    code = (
        "import sys; from torchcalli.cli import main; sys.argv[0] = 'torchcalli-optimize'; main()"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, "char=思", "brush=simple", "--cfg", "job"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "char: 思" in done.stdout and "kind: simple" in done.stdout
    where = subprocess.run(
        [sys.executable, "-c", "from torchcalli.cli import script_path as s; print(s('robot.py'))"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert where.stdout.strip() == str(site / "torchcalli" / "scripts" / "robot.py")


def test_an_unknown_command_is_one_line():
    code = "import sys; from torchcalli.cli import main; sys.argv[0] = 'torchcalli-nope'; main()"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().startswith("error: torchcalli-nope is not a torchcalli command")
