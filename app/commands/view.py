"""`graspmap view FILE.rrd`: open a saved recording in the Rerun viewer with graspmap's blueprint.

Spawns the native viewer; `--serve` serves the file to the web viewer instead (no display needed).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any
from urllib.parse import quote

from app.config import ConfigError, load_config
from app.sinks import APP_ID, DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, free_port, has_display
from app.streaming import make_blueprint


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `view`."""
    p = subparsers.add_parser(
        "view",
        help="open a saved .rrd in the Rerun viewer (with our blueprint)",
        description="Open a saved recording in the Rerun viewer with graspmap's default blueprint.",
    )
    p.add_argument("rrd", type=Path, metavar="FILE.rrd", help="a recording saved by a session")
    p.add_argument(
        "--config",
        type=Path,
        metavar="F.toml",
        help="config whose finger names the blueprint uses (default: the defaults, or "
        "the session.toml beside FILE.rrd)",
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="serve the file to the web viewer on localhost instead of a native window",
    )
    p.add_argument(
        "--grpc-port", type=int, default=DEFAULT_GRPC_PORT, help="gRPC port with --serve (0 = any free port)"
    )
    p.add_argument(
        "--web-port",
        type=int,
        default=DEFAULT_WEB_PORT,
        help="web viewer port with --serve (0 = any free port)",
    )
    p.set_defaults(run=run)
    return p


def viewer_command(
    rrd: Path, blueprint_rbl: Path, *, serve: bool, grpc_port: int, web_port: int
) -> list[str]:
    """The `rerun` CLI invocation that shows `rrd` with the blueprint file `blueprint_rbl`."""
    cmd = [sys.executable, "-m", "rerun_cli", str(rrd), str(blueprint_rbl)]
    if serve:
        cmd += [
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--port",
            str(grpc_port),
            "--web-viewer-port",
            str(web_port),
        ]
    return cmd


def run(args: argparse.Namespace) -> int:
    """Spawn (or serve) the viewer on the file and wait for it to exit."""
    rrd: Path = args.rrd
    if not rrd.is_file():
        raise ConfigError(f"recording {rrd} does not exist, expected an .rrd file")
    config = args.config
    if config is None and (rrd.parent / "session.toml").exists():
        config = rrd.parent / "session.toml"
    cfg = load_config(config)
    if not args.serve and not has_display():
        print(
            "graspmap view: no display (DISPLAY/WAYLAND_DISPLAY unset); serve it to the web "
            f"viewer instead: graspmap view {rrd} --serve   (then open the printed address)",
            file=sys.stderr,
        )
        return 2
    grpc_port = args.grpc_port or free_port()
    web_port = args.web_port or free_port()
    with tempfile.TemporaryDirectory(prefix="graspmap-view-") as tmp:
        rbl = Path(tmp) / "graspmap.rbl"
        make_blueprint(cfg).save(APP_ID, rbl)
        cmd = viewer_command(rrd, rbl, serve=args.serve, grpc_port=grpc_port, web_port=web_port)
        if args.serve:
            uri = quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
            print(
                f"graspmap view: web viewer: http://127.0.0.1:{web_port}/?url={uri} (Ctrl-C to stop)",
                file=sys.stderr,
            )
        try:
            return subprocess.call(cmd)
        except KeyboardInterrupt:
            return 0
