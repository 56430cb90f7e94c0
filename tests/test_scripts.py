"""scripts/test: chromium is installed only as root or in CI; elsewhere the command is printed."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _stubs(tmp: Path, uid: int) -> tuple[Path, Path]:
    """A PATH of stubs: ``id`` says ``uid``; python3, apt-get and sudo only log their calls; no chromium."""
    bin_dir, log = tmp / "bin", tmp / "calls.log"
    bin_dir.mkdir()
    for name, body in {
        "id": f"echo {uid}",
        "python3": f'echo "python3 $*" >> {log}',
        "apt-get": f'echo "apt-get $*" >> {log}',
        "sudo": f'echo "sudo $*" >> {log}; [ "$1" = -n ] && shift; "$@"',
    }.items():
        (bin_dir / name).write_text(f"#!/bin/sh\n{body}\n")
        (bin_dir / name).chmod(0o755)
    for tool in ("dirname", "sh"):
        exe = shutil.which(tool)
        assert exe is not None
        (bin_dir / tool).symlink_to(exe)
    return bin_dir, log


def _run(tmp: Path, uid: int, ci: str | None) -> tuple[subprocess.CompletedProcess[str], str]:
    bin_dir, log = _stubs(tmp, uid)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PATH"] = str(bin_dir)
    if ci is not None:
        env["CI"] = ci
    bash = shutil.which("bash")
    assert bash is not None
    proc = subprocess.run(
        [bash, str(ROOT / "scripts" / "test"), "-q"], env=env, capture_output=True, text=True
    )
    return proc, log.read_text() if log.exists() else ""


def test_on_a_laptop_it_prints_the_install_command_and_installs_nothing(tmp_path: Path) -> None:
    proc, calls = _run(tmp_path, 1000, None)
    assert proc.returncode == 0, proc.stderr
    assert "sudo apt-get install chromium" in proc.stderr and "browser test will skip" in proc.stderr
    assert "apt-get" not in calls and "sudo" not in calls
    assert "python3 -m pytest -q" in calls  # the tests still run


@pytest.mark.parametrize(("uid", "ci"), [(0, None), (1000, "true")])
def test_as_root_or_in_ci_it_installs_chromium(tmp_path: Path, uid: int, ci: str | None) -> None:
    proc, calls = _run(tmp_path, uid, ci)
    assert proc.returncode == 0, proc.stderr
    assert "apt-get install -y -qq chromium" in calls
    assert ("sudo -n apt-get" in calls) == (uid != 0)  # never a password prompt
    assert "python3 -m pytest -q" in calls


def test_the_browser_test_skips_only_outside_ci_and_root(monkeypatch: pytest.MonkeyPatch) -> None:
    import test_report_browser as browser

    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    monkeypatch.delenv("CI", raising=False)
    assert not browser.must_have_chromium()
    monkeypatch.setenv("CI", "true")
    assert browser.must_have_chromium()
    monkeypatch.delenv("CI")
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    assert browser.must_have_chromium()
