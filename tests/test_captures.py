"""Fixed captures in tests/data/: what the driver once made of a damaged byte stream must still be
what the decoder makes of it, and the capture loads as any recording does."""

from __future__ import annotations

import json

import numpy as np
from conftest import DATA

from devices.io.csv import load_samples
from devices.io.raw import redecode_raw
from devices.io.session import read_events, read_session

FAULTY = DATA / "virtual-faults-2s"


def test_the_faulty_capture_decodes_again_to_its_samples() -> None:
    recorded = load_samples(FAULTY)
    assert recorded.warnings == [] and recorded.rows == read_session(FAULTY)["session"]["rows"]
    again = redecode_raw(FAULTY)
    # raw.bin goes on past --seconds 2 (the bytes read while the session ended); samples.csv stops
    n = recorded.rows
    assert np.all(again.t_s[n:] >= 2.0) and recorded.batch.t_s[-1] < 2.0
    for name in ("t_s", "station", "xyz_cm", "frame", "flags", "distortion"):
        got = getattr(again, name)[:n]
        np.testing.assert_array_equal(got, getattr(recorded.batch, name), err_msg=name)


def test_the_faulty_capture_holds_every_fault() -> None:
    kinds = {ev["kind"] for ev in read_events(FAULTY)}
    assert {"skipped_bytes", "frame_gap", "error_flag"} <= kinds
    batch = load_samples(FAULTY).batch
    assert np.count_nonzero(batch.flags) > 0  # flagged records are recorded, not dropped
    assert np.all(np.diff(batch.t_s) >= 0) and batch.t_s[-1] < 2.0
    # every line of events.jsonl is whole (the session ended cleanly)
    lines = (FAULTY / "events.jsonl").read_text().splitlines()
    assert len(lines) == len(read_events(FAULTY)) and all(json.loads(x)["kind"] for x in lines)
