"""raw.bin: every byte read from the port, decoded again with the settings the session recorded.

`redecode_raw` checks that samples.csv holds exactly what came off the wire (the recorder writes
raw.bin as it is read; `devices.io.recorder`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from devices.errors import RecordingError
from devices.io.session import RAW_NAME, SESSION_NAME, read_events, read_session
from devices.records import DEFAULT_UPDATE_HZ, records_to_batch
from devices.samples import SampleBatch


def _acquisition_segments(session_dir: Path, raw_len: int) -> list[tuple[int, int, float]]:
    """(start, end, time offset) of each stretch of raw.bin read while acquiring: from each
    `configured` event to the next `link_lost` (or the next `configured`, or the end), with the
    session-time offset the acquisition thread applied to that connection (`time_offset` events).
    Without events: the whole file, offset 0."""
    marks: list[tuple[str, int, float]] = []
    for ev in read_events(session_dir):
        off = ev.get("raw_offset")
        kind = ev.get("kind")
        if isinstance(off, int) and kind in ("configured", "link_lost", "time_offset"):
            marks.append((kind, off, float((ev.get("data") or {}).get("offset_s", 0.0))))
    segments: list[tuple[int, int, float]] = []
    offset = 0.0
    for kind, off, value in marks:
        if kind == "configured":
            if segments and segments[-1][1] < 0:
                segments[-1] = (segments[-1][0], off, segments[-1][2])
            segments.append((off, -1, offset))
        elif kind == "link_lost" and segments and segments[-1][1] < 0:
            segments[-1] = (segments[-1][0], off, segments[-1][2])
        elif kind == "time_offset":
            offset = value
            if segments:
                segments[-1] = (segments[-1][0], segments[-1][1], offset)
    if not segments:
        return [(0, raw_len, 0.0)]
    return [(a, raw_len if b < 0 else b, o) for a, b, o in segments]


def redecode_raw(session_dir: str | Path) -> SampleBatch:
    """Decode a session's raw.bin again with the settings in its session.toml ([session.decoder]).

    raw.bin is cut into the stretches read while acquiring (events.jsonl marks where each
    connection's setup ended and where a link was lost); each is decoded with a fresh decoder,
    as the driver does after every (re)connection. Returns the data records of the configured
    stations in stream order as a SampleBatch (`records_to_batch` times; host times NaN).
    """
    from devices import protocol  # late: replay of CSV files must not need the codec

    d = Path(session_dir)
    data = read_session(d)
    dec = data.get("session", {}).get("decoder") or {}
    items = dec.get("items")
    fmt = str(dec.get("format", "binary"))
    if not items:
        raise RecordingError(
            f"{d / SESSION_NAME} has no [session.decoder] items, expected the "
            f"output list raw.bin was recorded with"
        )
    stations = {int(s) for s in dec.get("stations", ())}
    rate = dec.get("rate_hz") or data.get("config", {}).get("continuous_hz") or DEFAULT_UPDATE_HZ
    try:
        raw = (d / RAW_NAME).read_bytes()
    except OSError as err:
        raise RecordingError(f"cannot read {d / RAW_NAME}: {err}") from err
    batches = []
    segments = _acquisition_segments(d, len(raw))
    marked = segments != [(0, len(raw), 0.0)]
    for a, b, offset_s in segments:
        decoder = protocol.LibertyDecoder([int(i) for i in items], fmt)
        records = []
        # no flush at the end: bytes still pending when a link drops never became samples
        for x in decoder.feed(raw[a:b]):
            if isinstance(x, protocol.Banner) and marked:
                break  # the unit restarted while acquiring: the driver drops the link here
            if isinstance(x, protocol.LibertyRecord) and (not stations or x.station in stations):
                records.append(x)
        batch = records_to_batch(records, rate_hz=float(rate))
        if offset_s:
            batch = dataclasses.replace(batch, t_s=batch.t_s + offset_s)
        batches.append(batch)
    return SampleBatch.concat(batches)
