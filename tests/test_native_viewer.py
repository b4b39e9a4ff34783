"""The default sink with a display: spawn the native viewer, and keep the data in the session.

Runs a real X server (Xvfb, installed by .ci/run) so that the spawn path is exercised. Whether
Rerun's viewer can draw there depends on the machine's Mesa; the session must end cleanly and
leave a complete `.rrd` in its directory either way.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT
from rerun.chunk import RrdReader

pytestmark = pytest.mark.slow


def _free_display() -> int:
    for n in range(90, 140):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    raise RuntimeError("no free X display number")


def test_demo_with_a_display_spawns_and_saves_into_the_session(tmp_path: Path) -> None:
    xvfb = shutil.which("Xvfb")
    assert xvfb is not None, "Xvfb is needed (apt-get install xvfb; .ci/run installs it)"
    n = _free_display()
    server = subprocess.Popen(
        [xvfb, f":{n}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 10.0
        while not Path(f"/tmp/.X11-unix/X{n}").exists():
            assert server.poll() is None, "Xvfb exited"
            assert time.monotonic() < deadline, "Xvfb did not start"
            time.sleep(0.05)
        env = {k: v for k, v in os.environ.items() if k != "WAYLAND_DISPLAY"}
        env["DISPLAY"] = f":{n}"
        # run as .venv/bin/python would be without activating: the viewer must still be found
        env["PATH"] = "/usr/bin:/bin"
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        session = tmp_path / "session"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "app",
                "demo",
                "--seconds",
                "6",
                "--speed",
                "6",
                "--no-progress",
                "--record",
                str(session),
            ],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        server.terminate()  # a viewer still running loses its display and exits with it
        server.wait(10)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "spawned the Rerun viewer" in proc.stderr
    assert "also saving the recording to" in proc.stderr
    rrd = session / "session.rrd"
    paths = {ch.entity_path for ch in RrdReader(str(rrd)).stream()}
    assert {"/world/map/occupied", "/world/fingers/thumb", "/world/centroid"} <= paths
    assert (session / "samples.csv").is_file()
