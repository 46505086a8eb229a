"""Every script command in README.md's code blocks composes: its keys, values and
config groups are valid (``--cfg job``: Hydra prints the job's config, runs nothing).

What the commands do is tested where each job is; this keeps the README's lines from
drifting away from the schemas.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys

import pytest

from tests.conftest import REPO


def _commands() -> list[str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    found = []
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
        block = block.replace("\\\n", " ")
        for line in block.splitlines():
            line = re.sub(r"\s{2,}#.*$", "", line).strip()
            if line.startswith("python scripts/"):
                found.append(line)
    return found


COMMANDS = _commands()


def test_the_readme_has_commands():
    assert len(COMMANDS) >= 10
    scripts = {c.split()[1] for c in COMMANDS}
    assert all((REPO / s).is_file() for s in scripts), scripts


def _jobs(args: list[str]) -> list[list[str]]:
    """A multirun (``-m char=思,我``) as its single jobs (``char=思``, ``char=我``): Hydra
    prints no config of a sweep."""
    if "-m" not in args:
        return [args]
    args = [a for a in args if a != "-m"]
    swept = [i for i, a in enumerate(args) if re.match(r"^[\w.]+=[^\[(]*,", a)]
    if not swept:
        return [args]
    i = swept[0]
    key, _, values = args[i].partition("=")
    return [[*args[:i], f"{key}={v}", *args[i + 1 :]] for v in values.split(",")]


@pytest.mark.parametrize("command", COMMANDS)
def test_a_readme_command_composes(command, tmp_path):
    script, *args = shlex.split(command)[1:]
    for job in _jobs(args):
        proc = subprocess.run(
            [sys.executable, str(REPO / script), *job, "--cfg", "job"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip(), "Hydra printed no config"
    assert not [p for p in tmp_path.rglob("*") if p.is_file()], "--cfg job wrote files"
