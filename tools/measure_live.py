"""Measure the live app's Rerun cost: .rrd MB per minute and logging CPU as a fraction of a core.

`python tools/measure_live.py [--seconds 60] [--speed 1]` runs `graspmap demo` at 15 Hz polling and
at continuous 240 Hz, each once with `--save` and once `--headless`, and prints a table.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_demo(tmp: Path, name: str, seconds: float, speed: float, extra: list[str]) -> dict:
    """One demo subprocess; returns wall s, CPU s (user + sys of the child) and .rrd bytes."""
    rrd = tmp / f"{name}.rrd"
    sink = ["--headless"] if "headless" in name else ["--save", str(rrd)]
    cmd = [
        sys.executable,
        "-m",
        "app",
        "demo",
        "--seconds",
        str(seconds),
        "--speed",
        str(speed),
        "--record",
        str(tmp / f"{name}-session"),
        "--no-progress",
        *sink,
        *extra,
    ]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    p = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, check=False)
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "bytes": rrd.stat().st_size if rrd.exists() else 0}


def main(argv: list[str] | None = None) -> int:
    """Print the table of measurements."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="device seconds per run")
    ap.add_argument("--speed", type=float, default=1.0, help="demo --speed")
    args = ap.parse_args(argv)
    modes = {"poll15": [], "cont240": ["--continuous", "240"]}
    with tempfile.TemporaryDirectory(prefix="graspmap-measure-") as tmp_s:
        tmp = Path(tmp_s)
        print(f"demo, {args.seconds:g} s device time at --speed {args.speed:g}")
        print(
            f"{'mode':8} {'rrd MB/min':>10} {'CPU s save':>10} {'CPU s headless':>14} "
            f"{'logging, fraction of a core':>28}"
        )
        for mode, extra in modes.items():
            saved = run_demo(tmp, f"{mode}-save", args.seconds, args.speed, extra)
            bare = run_demo(tmp, f"{mode}-headless", args.seconds, args.speed, extra)
            mb_min = saved["bytes"] / 1e6 / (args.seconds / 60.0)
            # the demo runs `speed` device seconds per wall second
            frac = (saved["cpu_s"] - bare["cpu_s"]) / (args.seconds / args.speed)
            print(f"{mode:8} {mb_min:10.2f} {saved['cpu_s']:10.2f} {bare['cpu_s']:14.2f} {frac:28.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
