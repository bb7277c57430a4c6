"""The README's test command, as .ci/run runs it, with sudo present and as root without sudo.

The real command installs system packages and the project; here every program it calls is a
stand-in that records its arguments, in a PATH holding nothing else, so the test sees what the
shell would run where sudo exists and where it does not.
"""
from __future__ import annotations

import os
import shutil
import stat
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# programs .ci/run itself uses before it reaches the command
CI_TOOLS = ("awk", "dirname", "id")


def stand_in(folder, name, body="") -> None:
    path = folder / name
    path.write_text(f'#!/bin/sh\necho "{name} $*" >> "$CALLS"\n{body}')
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


def fake_machine(tmp_path, with_sudo: bool):
    """A copy of README.md and .ci/run, and a PATH of stand-ins (and sudo, if asked)."""
    if shutil.which("bash") is None or any(shutil.which(t) is None for t in CI_TOOLS):
        pytest.skip("needs bash, awk, dirname and id")
    repo = tmp_path / "repo"
    (repo / ".ci").mkdir(parents=True)
    shutil.copy(os.path.join(ROOT, "README.md"), repo / "README.md")
    shutil.copy(os.path.join(ROOT, ".ci", "run"), repo / ".ci" / "run")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in CI_TOOLS:
        (bin_dir / tool).symlink_to(shutil.which(tool))
    stand_in(bin_dir, "apt-get")
    # python3 -m venv .venv makes the activate script the command sources
    stand_in(bin_dir, "python3", 'mkdir=/bin/mkdir; [ -x "$mkdir" ] || mkdir=/usr/bin/mkdir\n'
                                 '"$mkdir" -p .venv/bin && : > .venv/bin/activate\n')
    stand_in(bin_dir, "pip")
    stand_in(bin_dir, "python")
    if with_sudo:
        stand_in(bin_dir, "sudo", 'exec "$@"\n')
    env = {"PATH": str(bin_dir), "CALLS": str(tmp_path / "calls"), "HOME": str(tmp_path)}
    return repo, env


def readme_test_command(readme) -> str:
    """The line after the marker's opening fence, as .ci/run's awk takes it."""
    lines = readme.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("<!-- ci: test command"))
    fence = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("```"))
    return lines[fence + 1]


@pytest.mark.parametrize("runner", ["ci", "by-hand"])
@pytest.mark.parametrize("with_sudo", [True, False], ids=["sudo", "root-without-sudo"])
def test_the_readme_test_command_runs_with_and_without_sudo(tmp_path, with_sudo, runner):
    repo, env = fake_machine(tmp_path, with_sudo)
    if runner == "ci":
        argv = [shutil.which("bash"), str(repo / ".ci" / "run")]
    else:  # pasted into a shell
        argv = [shutil.which("bash"), "-c", readme_test_command(repo / "README.md")]
    proc = subprocess.run(argv, cwd=repo, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    calls = (tmp_path / "calls").read_text().splitlines()
    apt = [line for line in calls if line.startswith("apt-get")]   # run, through sudo or not
    assert apt[0].endswith("apt-get update") and "apt-get install -y" in apt[1] and len(apt) == 2
    assert all(line.startswith("sudo apt-get") for line in calls if "sudo" in line)
    assert sum(line.startswith("sudo ") for line in calls) == (2 if with_sudo else 0)
    assert calls[-2:] == ['pip install .[test]', "python -m pytest"]
