"""`.ci/run` runs the README's quick start as written, in a fresh virtual environment, and fails
when the browser or X server the tests need cannot be installed."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from conftest import ROOT


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", quick, flags=re.S)]


def test_ci_runs_both_quick_start_commands_in_a_fresh_venv() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    first, second = _readme_commands()[:2]
    assert first in ci and second in ci
    assert ci.index("rm -rf .venv") < ci.index(first) < ci.index(second)
    assert "unset DISPLAY WAYLAND_DISPLAY" in ci  # the first command headless


def test_ci_fails_when_chromium_and_xvfb_cannot_be_installed(tmp_path: Path) -> None:
    # a copy of .ci/run in an empty tree, on a PATH with no chromium, no Xvfb and a failing apt-get
    (tmp_path / ".ci").mkdir()
    shutil.copy(ROOT / ".ci" / "run", tmp_path / ".ci" / "run")
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "apt-get").write_text("#!/bin/sh\nexit 100\n")
    (fake / "apt-get").chmod(0o755)
    for tool in ("dirname", "python3", "rm", "tee", "grep", "mktemp"):
        found = shutil.which(tool)
        if found:
            (fake / tool).symlink_to(found)
    bash = shutil.which("bash")
    assert bash is not None
    p = subprocess.run(
        [bash, str(tmp_path / ".ci" / "run")],
        env={"PATH": str(fake), "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1, p.stderr
    assert "ci: could not install chromium xvfb" in p.stderr
    assert not (tmp_path / ".venv").exists()  # it stopped before doing anything else
