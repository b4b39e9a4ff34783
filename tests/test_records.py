"""Records -> SampleBatch: one conversion and one device clock for the driver and for raw.bin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.protocol import LibertyRecord
from devices.records import DeviceClock, records_to_batch

U32 = 1 << 32


def _records(timestamps=None, frames=None, n: int = 6) -> list[LibertyRecord]:
    out = []
    for i in range(n):
        out.append(
            LibertyRecord(
                station=1 + i % 3,
                position=(float(i), 0.0, -1.0),
                timestamp_ms=None if timestamps is None else timestamps[i] % U32,
                frame=None if frames is None else frames[i] % U32,
            )
        )
    return out


def test_timestamps_unwrap_across_the_32_bit_limit() -> None:
    ts = [U32 - 8, U32 - 8, U32 - 4, U32 + 0, U32 + 4, U32 + 8]
    b = records_to_batch(_records(timestamps=ts))
    np.testing.assert_array_equal(b.t_s, (np.array(ts) - ts[0]) / 1000.0)


def test_frame_counts_unwrap_under_the_same_rule_at_the_given_rate() -> None:
    fr = [U32 - 2, U32 - 1, U32, U32 + 1, U32 + 2, U32 + 3]
    b = records_to_batch(_records(frames=fr), rate_hz=120.0)
    np.testing.assert_array_equal(b.t_s, (np.array(fr) - fr[0]) / 120.0)
    assert list(b.frame) == [f % U32 for f in fr]


def test_a_carried_clock_gives_the_same_times_however_records_are_split() -> None:
    ts = [U32 - 3000 + 4 * i for i in range(60)]
    recs = _records(timestamps=ts, n=60)
    whole = records_to_batch(recs, DeviceClock())
    clock = DeviceClock()
    parts = [records_to_batch(recs[i : i + 7], clock) for i in range(0, 60, 7)]
    np.testing.assert_array_equal(np.concatenate([p.t_s for p in parts]), whole.t_s)


def test_without_timestamp_or_frame_the_host_clock_counts_and_absent_items_are_minus_one() -> None:
    clock = DeviceClock()
    a = records_to_batch(_records(n=3), clock, host_t_s=100.0)
    b = records_to_batch(_records(n=3), clock, host_t_s=100.25)
    assert list(a.t_s) == [0.0, 0.0, 0.0] and list(b.t_s) == [0.25] * 3
    assert list(a.stylus) == [-1] * 3 and list(a.frame) == [-1] * 3 and a.quat_wxyz is None
    assert math.isnan(records_to_batch(_records(n=1)).t_s[0])  # a recording without host times


def test_a_bad_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="frame_hz"):
        DeviceClock(0.0)
