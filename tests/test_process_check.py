"""The suite's own process check (conftest.py): what it sees, so that its verdict can be trusted."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from conftest import live_descendants, stop_process, wait_for

SLEEPER = "import time; time.sleep(60)"


def test_a_running_child_is_seen_and_an_ended_one_is_not() -> None:
    proc = subprocess.Popen([sys.executable, "-c", SLEEPER])
    try:
        assert proc.pid in live_descendants()
    finally:
        stop_process(proc, signal.SIGTERM, timeout_s=10)
    assert proc.pid not in live_descendants()


def test_an_orphaned_grandchild_is_still_seen() -> None:
    """A command that dies and leaves its own child running (the leak the check exists for): the
    grandchild is re-parented to pytest, a child subreaper, instead of to init."""
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"import subprocess, sys; print(subprocess.Popen([sys.executable, '-c', {SLEEPER!r}]).pid)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert parent.stdout is not None
    orphan = int(parent.stdout.readline())
    parent.wait(10)
    try:
        wait_for(lambda: orphan in live_descendants(), timeout_s=5.0, what="the orphan re-parented here")
        with open(f"/proc/{orphan}/stat") as f:
            assert int(f.read().rsplit(")", 1)[1].split()[1]) == os.getpid()
    finally:
        os.kill(orphan, signal.SIGKILL)
        os.waitpid(orphan, 0)  # it is our child now: reap it
    assert orphan not in live_descendants()
