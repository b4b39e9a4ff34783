"""`graspmap demo`: a virtual Liberty explores a virtual object, through the real driver and protocol.

The virtual unit listens on 127.0.0.1 (a free port) in this process; the session is a live one.
"""

from __future__ import annotations

import argparse
from typing import Any

from app.commands._session_args import add_session_args, run_session, session_config
from app.config import ConfigError

#: The driver's fastest polling rate (wall-clock polls per second).
MAX_POLL_HZ = 240.0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `demo`."""
    p = subparsers.add_parser(
        "demo", help="map a virtual object explored by a virtual Liberty (no hardware needed)",
        description="Start a virtual Liberty in-process on 127.0.0.1 and run a live session "
                    "against it over TCP (socket://), through the real driver and protocol.")
    p.add_argument("--object", default="bottle", help="virtual object to explore (default bottle)")
    p.add_argument("--speed", type=float, default=1.0, metavar="K",
                   help="run the simulated clock K times faster than real time (default 1)")
    p.add_argument("--seed", type=int, default=0, help="exploration random seed (default 0)")
    p.add_argument("--continuous", type=int, choices=(120, 240), metavar="HZ",
                   help="continuous output at 120 or 240 Hz instead of polling at the config rate")
    p.add_argument("--faults", metavar="LIST",
                   help="line faults of the virtual unit, e.g. garbage,gaps,flags,drop=5")
    add_session_args(p, seconds_default=90.0)
    p.set_defaults(run=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the demo session; `--seconds` counts simulated (device) seconds."""
    from devices.driver import LibertyDriver
    from devices.virtual.device import Faults
    from devices.virtual.server import VirtualLibertyServer

    if not args.speed > 0:
        raise ConfigError(f"--speed is {args.speed}, expected a number > 0")
    cfg = session_config(args, continuous_hz=args.continuous)
    faults = Faults.parse(args.faults)
    server = VirtualLibertyServer(port=0, object_name=args.object, speed=args.speed,
                                  seed=args.seed, faults=faults)
    with server:
        # the device clock runs `speed` times faster, so poll that much faster (wall clock) to
        # sample at cfg.rate_hz in simulated time
        poll_hz = cfg.rate_hz * args.speed
        if cfg.continuous_hz is None and poll_hz > MAX_POLL_HZ:
            raise ConfigError(
                f"--speed {args.speed:g} at {cfg.rate_hz:g} Hz needs {poll_hz:g} polls per second, "
                f"expected at most {MAX_POLL_HZ:g}: use --speed <= {MAX_POLL_HZ / cfg.rate_hz:g} "
                f"or --continuous 240")

        def make_source(recorder: Any | None) -> Any:
            raw = recorder.on_raw if recorder is not None else None
            return lambda: LibertyDriver(server.url, stations=cfg.stations, baud=cfg.baud,
                                         rate_hz=poll_hz, continuous_hz=cfg.continuous_hz,
                                         orientation=cfg.orientation, contact=cfg.contact,
                                         hemisphere=cfg.hemisphere, raw_sink=raw)

        return run_session("demo", args, cfg, make_source,
                           identity=f"virtual Liberty ({args.object}, x{args.speed:g})")
