"""Simulations are experiments: `graspmap demo --seed N` writes the same samples and the same map at
any `--speed`, and under load (the two runs of each test run at once, on each other's cores)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, graspmap_argv, headless_env


def start_demo(out: Path, speed: float, *flags: str) -> subprocess.Popen[str]:
    """`graspmap demo` headless into `out/` (session directory and map.npz), as a child process."""
    out.mkdir(parents=True, exist_ok=True)  # --export is checked before the session makes anything
    argv = graspmap_argv("demo", "--seed", "7", "--seconds", "6", "--speed", str(speed), "--headless")
    argv += ["--no-progress", "--record", str(out / "session"), "--export", str(out / "map.npz"), *flags]
    return subprocess.Popen(
        argv, cwd=ROOT, env=headless_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@pytest.mark.parametrize(
    "flags",
    [("--moving", "--contact"), ("--continuous", "120", "--faults", "garbage,truncate,gaps,flags")],
    ids=["polling-moving-contact", "continuous-faults"],
)
def test_same_seed_same_samples_and_map_at_two_speeds(tmp_path: Path, flags: tuple[str, ...]) -> None:
    runs = {speed: tmp_path / f"x{speed:g}" for speed in (2.0, 12.0)}
    for out in runs.values():
        out.mkdir()
    procs = [start_demo(out, speed, *flags) for speed, out in runs.items()]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    slow, fast = runs.values()
    samples = (slow / "session" / "samples.csv").read_bytes()
    assert samples == (fast / "session" / "samples.csv").read_bytes()
    assert samples.count(b"\n") > 6 * 15 * 3  # every station, the whole 6 s
    with np.load(slow / "map.npz") as a, np.load(fast / "map.npz") as b:
        assert sorted(a) == sorted(b) and int(a["occupied_count"]) > 0
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
