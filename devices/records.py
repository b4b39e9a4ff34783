"""Decoded Liberty records -> `SampleBatch`: the one conversion, with the one device clock.

The driver converts what it reads as it reads it; `redecode_raw` converts a whole raw.bin again.
Both go through `records_to_batch` with a `DeviceClock`, so they give the same times bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from devices.samples import SampleBatch

#: The unit's update rate after power-up: the frame-count step of polled records.
DEFAULT_UPDATE_HZ = 240.0

_U32 = 1 << 32


class _Unwrapped:
    """A uint32 counter made monotonic: a step back by more than half the range is a wrap."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.wraps = 0
        self.first: int | None = None

    def since_first(self, raw: int) -> int:
        """Counts since the first value seen, wraps undone."""
        if self.last is not None and self.last - raw > _U32 // 2:
            self.wraps += 1
        self.last = raw
        value = raw + self.wraps * _U32
        if self.first is None:
            self.first = value
        return value - self.first


class DeviceClock:
    """Session time of one connection's records: seconds since its first record.

    From the record's timestamp item (ms) when it has one, else from its frame count at
    `frame_hz` (the continuous rate, or the unit's 240 Hz update rate when polled), else from the
    host clock (`host_t_s`, seconds since the first such record). Both counters are uint32 and
    wrap; a count that steps back by more than half the range has wrapped, under one rule for both.
    A new connection needs a new clock (the unit's counters restart).
    """

    def __init__(self, frame_hz: float = DEFAULT_UPDATE_HZ) -> None:
        if not (frame_hz > 0 and math.isfinite(frame_hz)):
            raise ValueError(f"frame_hz is {frame_hz!r}, expected a positive rate in Hz")
        self.frame_hz = float(frame_hz)
        self._timestamp = _Unwrapped()
        self._frame = _Unwrapped()
        self._host0: float | None = None

    def time_s(self, timestamp_ms: int | None, frame: int | None, host_t_s: float) -> float:
        """The session time (s) of one record, given in stream order."""
        if timestamp_ms is not None:
            return self._timestamp.since_first(int(timestamp_ms)) / 1000.0
        if frame is not None:
            return self._frame.since_first(int(frame)) / self.frame_hz
        if self._host0 is None:
            self._host0 = float(host_t_s)
        return float(host_t_s) - self._host0


def _position(r: Any) -> Any:
    if r.position is not None:
        return r.position
    return r.position_ext if r.position_ext is not None else (math.nan,) * 3


def records_to_batch(
    records: Sequence[Any],
    clock: DeviceClock | None = None,
    *,
    host_t_s: float = math.nan,
    rate_hz: float | None = None,
) -> SampleBatch:
    """Data records (protocol `LibertyRecord`, stream order) as a SampleBatch.

    clock: the connection's `DeviceClock`, carried from call to call (default: a new one at
    `rate_hz`, or DEFAULT_UPDATE_HZ, for a list that is a whole connection); host_t_s: the host
    time the records were read (`time.monotonic()`), NaN when unknown (a recording). Positions are
    in the unit's length unit (cm after `U1`), tracker frame; absent integer items are -1, absent
    quaternions NaN (the column exists when any record has one).
    """
    if clock is None:
        clock = DeviceClock(rate_hz or DEFAULT_UPDATE_HZ)
    n = len(records)
    if n == 0:
        return SampleBatch.empty()
    # one pass over the records (the driver's hot path at 240 Hz x 16 stations)
    time_s = clock.time_s
    t_s, station, xyz, frame, flags, distortion, stylus, sync, quats = ([] for _ in range(9))
    for r in records:
        t_s.append(time_s(r.timestamp_ms, r.frame, host_t_s))
        station.append(r.station)
        xyz.append(_position(r))
        frame.append(-1 if r.frame is None else r.frame)
        flags.append(r.error & 0xFF)
        distortion.append(-1 if r.distortion is None else r.distortion)
        stylus.append(-1 if r.stylus is None else r.stylus)
        sync.append(-1 if r.sync is None else r.sync)
        quats.append(r.quaternion)
    quat = None
    if any(q is not None for q in quats):
        nan4 = (math.nan,) * 4
        quat = np.array([nan4 if q is None else q for q in quats], dtype=np.float64)
    return SampleBatch.from_arrays(
        np.array(t_s, dtype=np.float64),
        np.array(station, dtype=np.int64),
        np.array(xyz, dtype=np.float64).reshape(n, 3),
        frame=np.array(frame, dtype=np.int64),
        flags=np.array(flags, dtype=np.uint8),
        distortion=np.array(distortion, dtype=np.int64),
        stylus=np.array(stylus, dtype=np.int64),
        sync=np.array(sync, dtype=np.int64),
        host_t_s=np.full(n, host_t_s),
        quat_wxyz=quat,
    )
