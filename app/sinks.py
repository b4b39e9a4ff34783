"""Where a session's Rerun stream goes: Rerun's usual sink flags (--save, --serve, --connect,
--headless) and the no-flag default (spawn a viewer with a display, else save into the session dir).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import socket
import sys
import uuid
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from urllib.parse import quote

import rerun as rr
import rerun.blueprint as rrb

from app.config import ConfigError

APP_ID = "graspmap"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"
#: Memory the --serve gRPC server may keep for late viewers (oldest data dropped past it).
SERVER_MEMORY_LIMIT = "512MiB"


def batcher_config() -> rr.ChunkBatcherConfig:
    """Batch rows for up to 2 s (or 4 MiB) before a chunk is cut, so files are not tiny chunks."""
    return rr.ChunkBatcherConfig(
        flush_tick=timedelta(seconds=2.0), flush_num_bytes=4 << 20, flush_num_rows=1 << 16
    )


def add_sink_args(parser: argparse.ArgumentParser) -> None:
    """Add --save, --serve, --connect, --headless (and the --serve ports) to a session command."""
    g = parser.add_argument_group("Rerun output (default: spawn a viewer, or save without a display)")
    g.add_argument("--save", metavar="FILE.rrd", type=Path, help="write the recording to this file")
    g.add_argument(
        "--serve", action="store_true", help="serve the web viewer on localhost (prints its address)"
    )
    g.add_argument(
        "--connect",
        metavar="URL",
        nargs="?",
        const=DEFAULT_CONNECT_URL,
        default=None,
        help=f"stream to a running viewer (default {DEFAULT_CONNECT_URL})",
    )
    g.add_argument(
        "--headless",
        action="store_true",
        help="no viewer; nothing is kept for Rerun unless --save is also given",
    )
    g.add_argument(
        "--grpc-port",
        type=int,
        default=DEFAULT_GRPC_PORT,
        help=f"gRPC port for --serve (0 = any free port; default {DEFAULT_GRPC_PORT})",
    )
    g.add_argument(
        "--web-port",
        type=int,
        default=DEFAULT_WEB_PORT,
        help=f"web viewer port for --serve (0 = any free port; default {DEFAULT_WEB_PORT})",
    )


def has_display() -> bool:
    """True when an X11 or Wayland display is available for the native viewer."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (for --grpc-port 0 / --web-port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


log = logging.getLogger(__name__)


@dataclass
class RerunOutput:
    """An open Rerun stream and what it is connected to.

    rec: the recording stream, or None when headless without --save (nothing is logged at all).
    save_path: the .rrd being written, if any.
    web_url: the web viewer address with --serve.
    messages: lines for the command to print (where the data goes).
    """

    rec: rr.RecordingStream | None
    save_path: Path | None = None
    web_url: str | None = None
    grpc_uri: str | None = None
    messages: list[str] = field(default_factory=list)
    _closed: bool = False

    @property
    def serving(self) -> bool:
        """True with --serve: the command may keep the process alive for the web viewer."""
        return self.web_url is not None

    def close(self) -> None:
        """Flush and disconnect every sink; the .rrd then has its footer."""
        if self._closed or self.rec is None:
            self._closed = True
            return
        self._closed = True
        try:
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as err:  # a viewer that went away: the file sink is flushed anyway
            log.warning("Rerun stream: %s (is the viewer still running?)", err)
        if not self.serving:
            self.rec.disconnect()

    def shutdown(self) -> None:
        """Close, then also stop a --serve gRPC server."""
        self.close()
        if self.rec is not None and self.serving:
            self.rec.disconnect()

    def __enter__(self) -> RerunOutput:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def _put_rerun_on_path() -> None:
    """Let Rerun's spawn find the `rerun` viewer installed beside this interpreter.

    Run as `.venv/bin/graspmap` without activating the venv, `rerun` is not on PATH and the spawn
    fails; rerun-sdk puts the viewer's launcher next to the interpreter that runs us.
    """
    if shutil.which("rerun") is not None:
        return
    bin_dir = Path(sys.executable).parent
    if (bin_dir / "rerun").exists() or (bin_dir / "rerun.exe").exists():
        os.environ["PATH"] = str(bin_dir) + os.pathsep + os.environ.get("PATH", "")


def open_output(
    args: argparse.Namespace, blueprint: rrb.Blueprint, session_dir: Path | None, *, app_id: str = APP_ID
) -> RerunOutput:
    """Create the recording stream and its sinks from the parsed sink flags.

    With no sink flag: the native viewer when a display exists, otherwise a file
    `<session_dir>/session.rrd` (a message says so). The blueprint goes with every sink.
    """
    save: Path | None = getattr(args, "save", None)
    serve = bool(getattr(args, "serve", False))
    connect: str | None = getattr(args, "connect", None)
    headless = bool(getattr(args, "headless", False))
    messages: list[str] = []
    spawn = False
    if not (save or serve or connect or headless):
        if has_display():
            spawn = True
            if session_dir is not None:
                # the viewer may die or be closed mid-session: keep the data in the session too
                save = Path(session_dir) / "session.rrd"
                messages.append(f"also saving the recording to {save}")
        else:
            if session_dir is None:
                raise ConfigError(
                    "no display and no session directory: give --save FILE.rrd, "
                    "--serve, --connect or --headless"
                )
            save = Path(session_dir) / "session.rrd"
            messages.append(
                f"no display (DISPLAY/WAYLAND_DISPLAY unset): saving the recording to "
                f"{save}; open it later with `graspmap view {save}`"
            )
    if headless and not (save or serve or connect):
        return RerunOutput(rec=None, messages=["headless: nothing is sent to Rerun"])

    rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4(), batcher_config=batcher_config())
    sinks: list[object] = []
    out = RerunOutput(rec=rec, messages=messages)
    if save is not None:
        save = Path(save)
        if save.suffix != ".rrd":
            raise ConfigError(f"--save {save}: expected a file name ending in .rrd")
        save.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(save))
        out.save_path = save
        if not messages:
            messages.append(f"saving the recording to {save}")
    if serve:
        grpc_port = args.grpc_port or free_port()
        web_port = args.web_port or free_port()
        server = rr.GrpcServerSink(
            bind_ip="127.0.0.1", port=grpc_port, server_memory_limit=SERVER_MEMORY_LIMIT
        )
        sinks.append(server)
        out.grpc_uri = server.uri
        out.web_url = f"http://127.0.0.1:{web_port}/?url={quote(server.uri, safe='')}"
        messages.append(f"web viewer: {out.web_url}")
        messages.append(f"native viewer: rerun {server.uri}")
    if spawn:
        port = free_port()
        _put_rerun_on_path()
        rec.spawn(port=port, connect=False, hide_welcome_screen=True)
        connect = f"rerun+http://127.0.0.1:{port}/proxy"
        messages.append("spawned the Rerun viewer")
    if connect:
        sinks.append(rr.GrpcSink(connect))
        if not spawn:
            messages.append(f"streaming to {connect}")
    rec.set_sinks(*sinks, default_blueprint=blueprint)  # type: ignore[arg-type]
    if serve:
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=out.grpc_uri)
    return out
