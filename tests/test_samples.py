"""Tests of devices.samples.SampleBatch: selection without copies where none is needed."""

from __future__ import annotations

import numpy as np
import pytest

from devices.samples import SampleBatch


def batch(n: int = 10) -> SampleBatch:
    t = np.arange(n) / 240.0
    return SampleBatch.from_arrays(t, np.arange(n) % 3 + 1, np.arange(3 * n, dtype=float).reshape(n, 3))


def test_absent_columns_are_constants_that_cost_no_memory() -> None:
    b = batch(1_000_000)
    for col in (b.frame, b.distortion, b.stylus, b.sync):
        assert col.shape == (1_000_000,) and col.strides == (0,) and int(col[123]) == -1
        with pytest.raises(ValueError):
            col[0] = 5  # read-only: a placeholder cannot be changed by accident
    assert b.flags.dtype == np.uint8 and int(b.flags.max()) == 0


def test_select_by_mask_indices_and_slice() -> None:
    b = batch()
    assert b.select(np.ones(len(b), dtype=bool)) is b
    odd = b.select(b.station == 2)
    assert odd.station.tolist() == [2, 2, 2]
    assert odd.xyz_cm.tolist() == b.xyz_cm[[1, 4, 7]].tolist()
    assert odd.frame.strides == (0,) and odd.frame.tolist() == [-1, -1, -1]
    picked = b.select(np.array([9, 0]))
    assert picked.t_s.tolist() == [b.t_s[9], b.t_s[0]]
    view = b.select(slice(2, 5))
    assert np.shares_memory(view.xyz_cm, b.xyz_cm) and len(view) == 3
    assert len(b.select(np.zeros(len(b), dtype=bool))) == 0


def test_select_keeps_a_shared_column_shared() -> None:
    t = np.arange(6) / 240.0
    b = SampleBatch.from_arrays(t, np.ones(6, dtype=np.int64), np.zeros((6, 3)), host_t_s=t)
    out = b.select(np.array([True, False, True, True, False, False]))
    assert np.shares_memory(out.host_t_s, out.t_s) and out.t_s.tolist() == [t[0], t[2], t[3]]
    assert SampleBatch.concat([out, out]).frame.tolist() == [-1] * 6
