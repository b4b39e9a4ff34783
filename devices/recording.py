"""Lossless session recording (samples.csv, raw.bin, session.toml, events.jsonl) and CSV loading.

The recorder is an acquisition listener that writes every batch as it arrives; `load_samples` reads a
samples CSV or a session directory back into one `SampleBatch`, fast (pyarrow) and with exact values.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import json
import logging
import math
import os
import re
import threading
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from devices.errors import RecordingError
from devices.samples import DeviceEvent, SampleBatch

log = logging.getLogger(__name__)

#: The columns every samples CSV starts with.
BASE_COLUMNS: tuple[str, ...] = ("time_s", "sensor", "x_cm", "y_cm", "z_cm")
#: Integer columns the recorder writes after the base ones (and the loader reads when present).
INT_COLUMNS: tuple[str, ...] = ("frame", "flags", "distortion", "stylus", "sync")
QUAT_COLUMNS: tuple[str, ...] = ("qw", "qx", "qy", "qz")
EULER_COLUMNS: tuple[str, ...] = ("az_deg", "el_deg", "roll_deg")
SAMPLES_NAME = "samples.csv"
RAW_NAME = "raw.bin"
SESSION_NAME = "session.toml"
EVENTS_NAME = "events.jsonl"
#: Version of the session directory layout written into session.toml.
FORMAT_VERSION = 1

_FLOAT_COLUMNS = frozenset(("time_s", "x_cm", "y_cm", "z_cm", *QUAT_COLUMNS, *EULER_COLUMNS))
_CHUNK_BYTES = 32 << 20  # parse in pieces this large so long loads can report progress
_BLOCK_BYTES = 4 << 20  # pyarrow's unit of parallel work inside a piece


def _graspmap_version() -> str:
    try:
        from importlib.metadata import version

        return version("graspmap")
    except Exception:  # not installed (a source checkout run in place)
        return "unknown"


def new_session_dir(root: str | Path = "recordings", now: _dt.datetime | None = None) -> Path:
    """Create and return a fresh `root/<YYYY-MM-DDTHH-MM-SS>[-N]/`; never reuses an existing one."""
    root_p = Path(root)
    root_p.mkdir(parents=True, exist_ok=True)
    stamp = (now or _dt.datetime.now()).strftime("%Y-%m-%dT%H-%M-%S")
    for n in range(10_000):
        candidate = root_p / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            candidate.mkdir()
        except FileExistsError:
            continue
        return candidate
    raise RecordingError(f"cannot create a new session directory under {root_p}: 10000 names taken")


# --------------------------------------------------------------------------------------------- TOML


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\r":
            out.append("\\r")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, Sequence):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return _toml_str(str(v))


def _toml_table(name: str, table: Mapping[str, Any]) -> list[str]:
    lines = [f"[{name}]"]
    subs: list[tuple[str, Mapping[str, Any]]] = []
    for k, v in table.items():
        if v is None:
            continue
        if isinstance(v, Mapping):
            subs.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    lines.append("")
    for k, sub in subs:
        lines += _toml_table(f"{name}.{_toml_key(k)}", sub)
    return lines


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_str(k)


# ----------------------------------------------------------------------------------------- recorder


def _columns_for(batch: SampleBatch | None, decoder_info: Mapping[str, Any] | None) -> list[str]:
    cols = [*BASE_COLUMNS, *INT_COLUMNS]
    if batch is not None:
        has_quat, has_euler = batch.quat_wxyz is not None, batch.euler_deg is not None
    else:
        items = [int(i) for i in (decoder_info or {}).get("items", ())]
        has_quat, has_euler = 7 in items, 4 in items or 5 in items
    if has_quat:
        cols += QUAT_COLUMNS
    if has_euler:
        cols += EULER_COLUMNS
    return cols


def format_rows(batch: SampleBatch, columns: Sequence[str]) -> str:
    """The CSV text of `batch` for `columns` (a header of the recorder), one line per sample.

    Floats are written with `repr` (the shortest text that parses back to the same float64), so a
    float32 position widened to float64 and any computed time round-trip exactly.
    """
    n = len(batch)
    if n == 0:
        return ""
    nan = np.full(n, np.nan)
    parts: list[list[Any]] = [batch.t_s.tolist(), batch.station.tolist()]
    parts += [batch.xyz_cm[:, 0].tolist(), batch.xyz_cm[:, 1].tolist(), batch.xyz_cm[:, 2].tolist()]
    parts += [getattr(batch, c).tolist() for c in INT_COLUMNS]
    if QUAT_COLUMNS[0] in columns:
        q = batch.quat_wxyz
        parts += [(nan if q is None else q[:, i]).tolist() for i in range(4)]
    if EULER_COLUMNS[0] in columns:
        e = batch.euler_deg
        parts += [(nan if e is None else e[:, i]).tolist() for i in range(3)]
    # one %-format per row: ints as %d, floats as %r (repr: exact round trip)
    fmt = ",".join("%r" if c in _FLOAT_COLUMNS else "%d" for c in columns) + "\n"
    return "".join([fmt % row for row in zip(*parts, strict=True)])


class SessionRecorder:
    """Writes a session directory as acquisition goes; an acquisition listener and a context manager.

    Files: `samples.csv` (every sample, exact values), `raw.bin` (every byte read from the port),
    `session.toml` (the experiment config, plus a `[session]` table: start/end time, identity,
    graspmap version, decoder settings for raw.bin, counts), `events.jsonl` (device events, each
    with the raw.bin offset and samples.csv row count when it was seen).
    Each batch and each raw chunk is written to the OS at once (so SIGKILL loses at most the write in
    flight); files are fsync-ed at most once per `fsync_interval_s` while data flows, and at close.
    Thread-safe: the acquisition thread calls `on_*`, any thread may call `close`.
    """

    def __init__(
        self,
        directory: str | Path | None = None,
        *,
        config_toml: str,
        identity: str = "",
        decoder_info: Mapping[str, Any] | None = None,
        fsync_interval_s: float = 1.0,
    ) -> None:
        self.directory = new_session_dir() if directory is None else Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RecordingError(f"cannot create session directory {self.directory}: {err}") from err
        samples = self.directory / SAMPLES_NAME
        if samples.exists() and samples.stat().st_size > 0:
            raise RecordingError(f"{samples} already holds a recording, expected a new session directory")
        try:
            parsed = tomllib.loads(config_toml)
        except tomllib.TOMLDecodeError as err:
            raise RecordingError(f"config_toml is not valid TOML ({err}), expected a [config] table") from err
        if "session" in parsed:
            raise RecordingError("config_toml already has a [session] table, expected only the config")
        self.config_toml = config_toml
        self.identity = identity
        self.decoder_info: dict[str, Any] = dict(decoder_info or {})
        self.fsync_interval_s = float(fsync_interval_s)
        self.start_time = _dt.datetime.now().astimezone()
        self.rows = 0
        self.batches = 0
        self.raw_bytes = 0
        self.events = 0
        self.event_counts: dict[str, int] = {}
        self.closed = False
        self._lock = threading.Lock()
        self._columns: list[str] | None = None
        self._mismatch_logged = False
        try:
            self._samples = open(samples, "w", encoding="ascii", newline="\n")  # noqa: SIM115
            self._raw = open(self.directory / RAW_NAME, "wb")  # noqa: SIM115
            self._events = open(self.directory / EVENTS_NAME, "w", encoding="utf-8")  # noqa: SIM115
        except OSError as err:
            raise RecordingError(f"cannot create files in {self.directory}: {err}") from err
        self._last_fsync = time.monotonic()
        self._write_session(final=False)
        if self.decoder_info.get("items"):
            self._start_samples(None)

    # --- listener interface
    def on_batch(self, batch: SampleBatch) -> None:
        """Append `batch` to samples.csv and hand it to the OS."""
        if not len(batch):
            return
        with self._lock:
            self._check_open()
            if self._columns is None:
                self._start_samples(batch)
            cols = self._columns
            assert cols is not None
            if not self._mismatch_logged and (
                (QUAT_COLUMNS[0] in cols) != (batch.quat_wxyz is not None)
                or (EULER_COLUMNS[0] in cols) != (batch.euler_deg is not None)
            ):
                self._mismatch_logged = True
                log.warning(
                    "orientation columns of a batch differ from the samples.csv header %s; "
                    "missing values are written as nan, extra ones are not recorded",
                    cols,
                )
            self._write(self._samples, format_rows(batch, cols))
            self.rows += len(batch)
            self.batches += 1
            self._maybe_fsync()

    def on_raw(self, data: bytes) -> None:
        """Append bytes read from the port to raw.bin, unchanged."""
        if not data:
            return
        with self._lock:
            self._check_open()
            self._write(self._raw, data)
            self.raw_bytes += len(data)
            self._maybe_fsync()

    def on_event(self, event: DeviceEvent) -> None:
        """Append a device event to events.jsonl.

        An `identity` event fills in the identity when none was given; a `configured` event whose
        data holds `items` (and `format`) fills in the decoder settings when none were given; both
        rewrite session.toml at once.
        """
        with self._lock:
            if self.closed:
                return  # events may trail the end of a session (e.g. "end"): not an error
            # raw_offset: where in raw.bin the event happened (redecode_raw cuts raw.bin there)
            rec = {
                "kind": event.kind,
                "message": event.message,
                "t_s": event.t_s,
                "data": event.data,
                "host_t_s": time.monotonic(),
                "raw_offset": self.raw_bytes,
                "rows": self.rows,
            }
            line = json.dumps(rec, default=str, allow_nan=True) + "\n"
            self._write(self._events, line)
            self.events += 1
            self.event_counts[event.kind] = self.event_counts.get(event.kind, 0) + 1
            changed = False
            if event.kind == "identity" and not self.identity and event.message:
                self.identity, changed = str(event.message), True
            if event.kind == "configured" and "items" in event.data and not self.decoder_info:
                self.decoder_info = {
                    k: v
                    for k, v in event.data.items()
                    if isinstance(v, str | int | float | bool | list | tuple)
                }
                changed = True
            if changed:
                self._write_session(final=False)

    def tick(self) -> None:
        """Fsync if one is due (the acquisition thread calls this on every loop turn)."""
        with self._lock:
            if not self.closed:
                self._maybe_fsync()

    def close(self) -> None:
        """Flush, fsync and close every file; rewrite session.toml with the end time and counts."""
        with self._lock:
            if self.closed:
                return
            if self._columns is None:
                self._start_samples(None)  # a session without samples still has a loadable header
            self.closed = True
            for f in (self._samples, self._raw, self._events):
                try:
                    f.flush()
                    os.fsync(f.fileno())
                finally:
                    f.close()
            self._write_session(final=True)

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --- internals
    def _check_open(self) -> None:
        if self.closed:
            raise RecordingError(f"session recorder for {self.directory} is closed")

    def _start_samples(self, batch: SampleBatch | None) -> None:
        self._columns = _columns_for(batch, self.decoder_info)
        self._write(self._samples, ",".join(self._columns) + "\n")

    def _write(self, f: Any, data: str | bytes) -> None:
        try:
            f.write(data)
            f.flush()
        except OSError as err:
            raise RecordingError(f"cannot write to {f.name}: {err}") from err

    def _maybe_fsync(self) -> None:
        now = time.monotonic()
        if now - self._last_fsync < self.fsync_interval_s:
            return
        self._last_fsync = now
        try:
            for f in (self._samples, self._raw, self._events):
                os.fsync(f.fileno())
        except OSError as err:
            raise RecordingError(f"cannot sync files in {self.directory}: {err}") from err

    def _write_session(self, *, final: bool) -> None:
        session: dict[str, Any] = {
            "format_version": FORMAT_VERSION,
            "start_time": self.start_time.isoformat(timespec="milliseconds"),
            "identity": self.identity,
            "graspmap_version": _graspmap_version(),
            "samples_file": SAMPLES_NAME,
            "raw_file": RAW_NAME,
        }
        if final:
            session["end_time"] = _dt.datetime.now().astimezone().isoformat(timespec="milliseconds")
            session["rows"] = self.rows
            session["batches"] = self.batches
            session["raw_bytes"] = self.raw_bytes
            session["events"] = dict(sorted(self.event_counts.items()))
        session["decoder"] = self.decoder_info
        text = self.config_toml.rstrip("\n") + "\n\n" + "\n".join(_toml_table("session", session))
        path = self.directory / SESSION_NAME
        tmp = path.with_name(SESSION_NAME + ".tmp")
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except OSError as err:
            raise RecordingError(f"cannot write {path}: {err}") from err


def read_session(directory: str | Path) -> dict[str, Any]:
    """The parsed session.toml of a session directory (raises RecordingError if missing or invalid)."""
    path = Path(directory) / SESSION_NAME
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RecordingError(f"{path} does not exist, expected a session directory") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise RecordingError(f"{path} is not valid TOML: {err}") from err


# ------------------------------------------------------------------------------------------ loading


@dataclass(frozen=True)
class LoadedSamples:
    """What `load_samples` read.

    batch: the samples with finite time and coordinates, in file order.
    rows: complete data rows in the file (skipped ones included); len(batch) = rows - skipped_nonfinite.
    skipped_nonfinite: rows dropped for a NaN or infinite time or coordinate.
    warnings: one line each (skipped rows, an ignored partial last line, no samples).
    path: the CSV file read.
    """

    batch: SampleBatch
    rows: int
    skipped_nonfinite: int
    warnings: list[str] = field(default_factory=list)
    path: Path = Path()


def _resolve(path: str | Path) -> tuple[Path, bool]:
    p = Path(path)
    if p.is_dir():
        csv = p / SAMPLES_NAME
        if not csv.is_file():
            raise RecordingError(f"{p} is a directory without {SAMPLES_NAME}, expected a session directory")
        return csv, True
    if not p.exists():
        raise RecordingError(f"{p} does not exist, expected a samples CSV or a session directory")
    return p, (p.parent / SESSION_NAME).is_file() and p.name == SAMPLES_NAME


def _is_number(text: str) -> bool:
    t = text.strip()
    if not t or "_" in t:
        return False
    try:
        float(t)
    except ValueError:
        return False
    return True


def _unquote(name: str) -> str:
    """A header name without its CSV quotes (pyarrow's `write_csv` quotes every name)."""
    if len(name) >= 2 and name[0] == name[-1] == '"':
        return name[1:-1].replace('""', '"')
    return name


def _quote(text: str, limit: int = 60) -> str:
    return repr(text if len(text) <= limit else text[:limit] + "...")


class _Careful:
    """The slow, exact second pass: finds the first bad line of a CSV body and says what is wrong."""

    def __init__(self, name: str, names: list[str], wanted: dict[str, int]) -> None:
        self.name, self.names, self.wanted = name, names, wanted

    def check(self, body: bytes, first_line: int) -> None:
        for k, raw_line in enumerate(body.split(b"\n")):
            line = raw_line.decode("utf-8", errors="replace").rstrip("\r")
            if not line.strip():
                continue
            self.check_line(line, first_line + k)

    def check_line(self, line: str, lineno: int) -> None:
        fields = line.split(",")
        where = f"line {lineno} of {self.name}"
        if len(fields) != len(self.names):
            raise RecordingError(
                f"{where}: {len(fields)} fields ({_quote(line)}), expected {len(self.names)} as in the header"
            )
        for col, i in self.wanted.items():
            v = fields[i]
            if not _is_number(v):
                expected = "a station number (an integer)" if col == "sensor" else "a number"
                raise RecordingError(f"{where}: {col} is {_quote(v.strip())}, expected {expected}")
            if col in _FLOAT_COLUMNS:
                continue
            f = float(v)
            if not (math.isfinite(f) and f == int(f)):
                expected = "a station number (an integer)" if col == "sensor" else "an integer"
                raise RecordingError(f"{where}: {col} is {_quote(v.strip())}, expected {expected}")
            if col == "flags" and not 0 <= f <= 255:
                raise RecordingError(f"{where}: flags is {v.strip()!r}, expected an error byte 0-255")


def _line_numbers_of_rows(data: np.ndarray, body_start: int, first_line: int, rows: np.ndarray) -> np.ndarray:
    """File line numbers (1-based) of data rows `rows` (0-based, empty lines not counted)."""
    body = data[body_start:]
    nl = np.flatnonzero(body == 10)
    starts = np.concatenate(([0], nl + 1))
    ends = np.concatenate((nl, [len(body)]))
    length = ends - starts
    # a line holding only "\r" is empty too
    cr_only = (length == 1) & (body[np.minimum(starts, max(len(body) - 1, 0))] == 13)
    nonempty = np.flatnonzero((length > 0) & ~cr_only)
    return first_line + nonempty[rows]


def load_samples(path: str | Path, progress: Callable[[float], None] | None = None) -> LoadedSamples:
    """Read a samples CSV (or a session directory's samples.csv) into one SampleBatch.

    The header must start with `time_s,sensor,x_cm,y_cm,z_cm`; the known extra columns (frame, flags,
    distortion, stylus, sync, qw..qz, az_deg..roll_deg) are read when present, other columns are
    ignored. Rows with a NaN or infinite time or coordinate are skipped and counted; a partial last
    line (no line end: a recording cut off mid-write) is ignored with a warning. Any other bad field
    raises RecordingError naming the file, the line and the value. `progress(fraction)` is called
    after each 32 MB piece of a large file.
    """
    csv_path, from_session = _resolve(path)
    name = csv_path.name if not from_session else f"{csv_path.parent.name}/{csv_path.name}"
    try:
        mm = pa.memory_map(str(csv_path), "r")
        buf = mm.read_buffer()
    except OSError as err:
        raise RecordingError(f"cannot read {csv_path}: {err}") from err
    data = np.frombuffer(buf, dtype=np.uint8) if buf.size else np.empty(0, np.uint8)
    warnings: list[str] = []

    # --- header
    if not data.size or (not bytes(data[:4096]).strip() and not bytes(data).strip()):
        raise RecordingError(
            f"{name} is empty, expected a header starting {','.join(BASE_COLUMNS)} and one row per sample"
        )
    nl = np.flatnonzero(data[: 1 << 16] == 10)
    header_end = int(nl[0]) if nl.size else (len(data) if len(data) < (1 << 16) else -1)
    if header_end < 0:
        raise RecordingError(f"{name}: line 1 is longer than 64 KiB, expected a CSV header")
    header = bytes(data[:header_end]).decode("utf-8", errors="replace").lstrip("\ufeff").rstrip("\r")
    names = [_unquote(h.strip()) for h in header.split(",")]
    if tuple(names[:5]) != BASE_COLUMNS:
        missing = [c for c in BASE_COLUMNS if c not in names]
        why = f"missing {', '.join(missing)}" if missing else "columns in another order"
        raise RecordingError(
            f"line 1 of {name}: header is {_quote(header)}, expected it to start "
            f"with {','.join(BASE_COLUMNS)} ({why})"
        )
    body_start = min(header_end + 1, len(data))
    known = (*BASE_COLUMNS, *INT_COLUMNS, *QUAT_COLUMNS, *EULER_COLUMNS)
    wanted: dict[str, int] = {}
    for i, c in enumerate(names):
        if c in known and c not in wanted:  # a repeated column: the first one counts
            wanted[c] = i
    if any(c in wanted for c in QUAT_COLUMNS) and not all(c in wanted for c in QUAT_COLUMNS):
        for c in QUAT_COLUMNS:
            wanted.pop(c, None)
        warnings.append(f"{name}: quaternion columns incomplete (need qw,qx,qy,qz), ignored")
    if any(c in wanted for c in EULER_COLUMNS) and not all(c in wanted for c in EULER_COLUMNS):
        for c in EULER_COLUMNS:
            wanted.pop(c, None)
        warnings.append(f"{name}: Euler columns incomplete (need az_deg,el_deg,roll_deg), ignored")
    # column names must be unique for arrow; rename unknown duplicates
    seen: dict[str, int] = {}
    arrow_names = []
    for i, c in enumerate(names):
        seen[c] = seen.get(c, 0) + 1
        arrow_names.append(c if seen[c] == 1 and c else f"_col{i}")
    careful = _Careful(name, names, wanted)

    # --- the last line: keep it only if it is complete
    body_end = len(data)
    if body_end > body_start and data[-1] != 10:
        tail_nl = np.flatnonzero(data[body_start:] == 10)
        cut = body_start + (int(tail_nl[-1]) + 1 if tail_nl.size else 0)
        tail = bytes(data[cut:]).decode("utf-8", errors="replace").rstrip("\r")
        if tail.strip():
            lineno = 2 + int(tail_nl.size)
            keep = False
            if not from_session:  # a hand-made CSV may just lack the final line end
                try:
                    careful.check_line(tail, lineno)
                    keep = True
                except RecordingError:
                    keep = False
            if not keep:
                body_end = cut
                warnings.append(
                    f"line {lineno} of {name}: partial last line {_quote(tail)} "
                    f"(no line end: the recording was cut off mid-write), ignored"
                )

    # --- fast parse, in pieces
    bounds = [body_start]
    while bounds[-1] < body_end:
        nxt = bounds[-1] + _CHUNK_BYTES
        if nxt >= body_end:
            bounds.append(body_end)
            break
        window = data[nxt : min(nxt + (1 << 20), body_end)]
        hit = np.flatnonzero(window == 10)
        bounds.append(nxt + int(hit[0]) + 1 if hit.size else body_end)
    parser = _FastParser(arrow_names, wanted)
    acc = _Accumulator(wanted, body_end - body_start)
    for a, b in itertools.pairwise(bounds):
        try:
            table = parser.read(buf.slice(a, b - a))
        except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
            first_line = 2 + int(np.count_nonzero(data[body_start:a] == 10))
            careful.check(bytes(data[a:b]), first_line)
            raise RecordingError(f"{name}: cannot parse ({err}), expected numeric CSV") from err
        bad_station = acc.add(table, bytes_done=b - body_start)
        del table  # arrow's pool reuses this piece's memory for the next one
        if bad_station is not None:  # a station written as a float that is not an integer
            lineno = int(_line_numbers_of_rows(data[:body_end], body_start, 2, np.array([bad_station]))[0])
            careful.check_line(_line_text(data, body_start, lineno), lineno)
            raise RecordingError(f"line {lineno} of {name}: sensor is not valid, expected an integer")
        if progress is not None and len(bounds) > 2:
            progress((b - body_start) / max(1, body_end - body_start))
    out = acc.result()
    rows = acc.n
    t_s, xyz = out["time_s"], out["xyz"]
    # one cheap pass over contiguous memory first; the per-row mask only when something is off
    if np.isfinite(t_s).all() and np.isfinite(xyz).all():
        skipped, finite = 0, None
    else:
        finite = np.isfinite(t_s) & np.isfinite(xyz).all(axis=1)
        skipped = int(rows - np.count_nonzero(finite))
        first = int(np.flatnonzero(~finite)[0])
        lineno = int(_line_numbers_of_rows(data[:body_end], body_start, 2, np.array([first]))[0])
        warnings.append(
            f"{name}: {skipped} row(s) with a NaN or infinite time or coordinate "
            f"skipped (first at line {lineno})"
        )
    # the file holds no host time: host_t_s shares the t_s array rather than copying it
    batch = SampleBatch.from_arrays(
        t_s,
        out["sensor"],
        xyz,
        frame=out.get("frame"),
        flags=out.get("flags"),
        distortion=out.get("distortion"),
        stylus=out.get("stylus"),
        sync=out.get("sync"),
        host_t_s=t_s,
        quat_wxyz=out.get("quat"),
        euler_deg=out.get("euler"),
    )
    if finite is not None:
        batch = batch.select(finite)
    if rows == 0:
        warnings.append(f"{name}: no samples (a header and no rows)")
    for w in warnings:
        log.warning("%s", w)
    if progress is not None:
        progress(1.0)
    return LoadedSamples(batch=batch, rows=rows, skipped_nonfinite=skipped, warnings=warnings, path=csv_path)


class _FastParser:
    """pyarrow's multi-threaded CSV reader over one piece of the body, with explicit column types.

    Only the wanted columns are converted (the others are tokenised and dropped). Stations are read
    as integers; a piece where that fails (a station written `2.0`) is read again with float
    stations, checked afterwards. Flags are read as uint8, so a value outside 0-255 fails the parse
    and the careful pass names it.
    """

    def __init__(self, arrow_names: list[str], wanted: Mapping[str, int]) -> None:
        types: dict[str, pa.DataType] = {}
        for c in wanted:
            if c in _FLOAT_COLUMNS:
                types[c] = pa.float64()
            else:
                types[c] = pa.uint8() if c == "flags" else pa.int64()
        self.types = types
        self.read_opts = pacsv.ReadOptions(
            column_names=arrow_names, use_threads=True, block_size=_BLOCK_BYTES
        )
        self.parse_opts = pacsv.ParseOptions(newlines_in_values=False, ignore_empty_lines=True)
        self.include = [arrow_names[i] for i in wanted.values()]

    def _convert(self, types: Mapping[str, pa.DataType]) -> pacsv.ConvertOptions:
        return pacsv.ConvertOptions(
            column_types=dict(types),
            include_columns=self.include,
            null_values=[],
            strings_can_be_null=False,
            quoted_strings_can_be_null=False,
        )

    def read(self, piece: pa.Buffer) -> pa.Table:
        try:
            return self._read(piece, self.types)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            return self._read(piece, {**self.types, "sensor": pa.float64()})

    def _read(self, piece: pa.Buffer, types: Mapping[str, pa.DataType]) -> pa.Table:
        return pacsv.read_csv(
            pa.BufferReader(piece),
            read_options=self.read_opts,
            parse_options=self.parse_opts,
            convert_options=self._convert(types),
        )


class _Accumulator:
    """Copies each parsed piece once into the final numpy arrays, so no concatenation is needed.

    The arrays are sized from the first piece's bytes per row (plus a margin) and grow when the
    estimate falls short; the unused tail is never touched, so it costs no memory.
    """

    def __init__(self, wanted: Mapping[str, int], body_bytes: int) -> None:
        self.wanted = wanted
        self.body_bytes = body_bytes
        self.n = 0
        self.cap = 0
        self.arrays: dict[str, np.ndarray] = {}
        # target array and column index per CSV column
        self.layout: dict[str, tuple[str, int | None]] = {
            "time_s": ("time_s", None),
            "sensor": ("sensor", None),
        }
        for j, c in enumerate(("x_cm", "y_cm", "z_cm")):
            self.layout[c] = ("xyz", j)
        for c in INT_COLUMNS:
            if c in wanted:
                self.layout[c] = (c, None)
        for group, names in (("quat", QUAT_COLUMNS), ("euler", EULER_COLUMNS)):
            if names[0] in wanted:
                for j, c in enumerate(names):
                    self.layout[c] = (group, j)

    def _shape(self, key: str, n: int) -> tuple[tuple[int, ...], type]:
        width = {"xyz": 3, "quat": 4, "euler": 3}.get(key)
        dtype = np.float64 if width or key == "time_s" else (np.uint8 if key == "flags" else np.int64)
        return ((n,) if width is None else (n, width)), dtype

    def _reserve(self, need: int, bytes_done: int) -> None:
        if need <= self.cap:
            return
        per_row = max(bytes_done, 1) / max(need, 1)
        cap = max(need, int(self.body_bytes / per_row * 1.02) + 1024, self.cap + self.cap // 2)
        for key in {k for k, _ in self.layout.values()}:
            shape, dtype = self._shape(key, cap)
            new = np.empty(shape, dtype=dtype)
            if key in self.arrays:
                new[: self.n] = self.arrays[key][: self.n]
            self.arrays[key] = new
        self.cap = cap

    def add(self, table: pa.Table, bytes_done: int) -> int | None:
        """Append a parsed piece; the 0-based row of a non-integer float station, else None."""
        m = int(table.num_rows)
        self._reserve(self.n + m, bytes_done)
        bad: int | None = None
        for c, (key, j) in self.layout.items():
            at = self.n
            target = self.arrays[key] if j is None else self.arrays[key][:, j]
            for chunk in table.column(c).chunks:
                values = chunk.to_numpy(zero_copy_only=False)
                k = len(values)
                if c == "sensor" and values.dtype.kind == "f":
                    wrong = ~np.isfinite(values) | (values != np.round(values))
                    if wrong.any() and bad is None:
                        bad = at + int(np.flatnonzero(wrong)[0])
                        values = np.where(wrong, 0.0, values)
                target[at : at + k] = values
                at += k
        self.n += m
        return bad

    def result(self) -> dict[str, np.ndarray]:
        """Every array cut to the rows read: views, no copies."""
        if not self.cap:
            self._reserve(1, 1)
        return {k: a[: self.n] for k, a in self.arrays.items()}


def _line_text(data: np.ndarray, body_start: int, lineno: int) -> str:
    nl = np.flatnonzero(data == 10)
    start = 0 if lineno == 1 else int(nl[lineno - 2]) + 1
    end = int(nl[lineno - 1]) if lineno - 1 < nl.size else len(data)
    return bytes(data[start:end]).decode("utf-8", errors="replace").rstrip("\r")


def write_bench_csv(path: str | Path, rows: int, quaternions: bool = False) -> float:
    """Write a recorder-format samples CSV of `rows` rows (3 stations at 240 Hz, float32 positions
    widened as the decoder does); returns the seconds the writing took."""
    rng = np.random.default_rng(0)
    n = int(rows)
    t = np.arange(n) // 3 / 240.0
    st = np.arange(n) % 3 + 1
    xyz = rng.normal(30, 5, size=(n, 3)).astype(np.float32).astype(np.float64)
    q = None
    if quaternions:
        q = rng.normal(size=(n, 4)).astype(np.float32).astype(np.float64)
    batch = SampleBatch.from_arrays(t, st, xyz, frame=np.arange(n) // 3, flags=np.zeros(n), quat_wxyz=q)
    cols = _columns_for(batch, None)
    t0 = time.perf_counter()
    with open(path, "w", encoding="ascii") as f:
        f.write(",".join(cols) + "\n")
        step = 100_000
        for i in range(0, n, step):
            f.write(format_rows(batch.select(slice(i, i + step)), cols))  # type: ignore[arg-type]
    return time.perf_counter() - t0


def bench_load(
    rows: int = 2_600_000, directory: str | Path | None = None, quaternions: bool = False, repeat: int = 1
) -> dict[str, float]:
    """Write a samples CSV of `rows` rows as the recorder does, time `load_samples` on it.

    Returns {"rows", "bytes", "write_s", "load_s" (best of `repeat` loads), "first_load_s" (the
    first load in this process includes pyarrow's start-up), "rows_per_s"}; the file is deleted.
    """
    import tempfile

    n = int(rows)
    times: list[float] = []
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        out = Path(tmp) / "bench.csv"
        write_s = write_bench_csv(out, n, quaternions)
        size = out.stat().st_size
        for _ in range(max(1, int(repeat))):
            t0 = time.perf_counter()
            loaded = load_samples(out)
            times.append(time.perf_counter() - t0)
            if loaded.rows != n:
                raise RecordingError(f"bench: loaded {loaded.rows} rows, expected {n}")
            del loaded
    load_s = min(times)
    return {
        "rows": float(n),
        "bytes": float(size),
        "write_s": write_s,
        "load_s": load_s,
        "first_load_s": times[0],
        "rows_per_s": n / load_s,
    }
