"""Tests of the sensor models (paper, decay, hit) against hand-computed evidence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.errors import MappingError
from mapping.grid import LOGODDS_SCALE, GridSpec, ProbabilisticMap, logit
from mapping.sensor_models import (
    L_EPS,
    DecayModel,
    HitModel,
    PaperModel,
    SensorModel,
    make_model,
)

SPEC = GridSpec((0.0, 0.0, 0.0), side_cm=5.0, cell_cm=0.5)  # 10 cells per axis


def test_make_model_names_and_protocol() -> None:
    for name, cls in (("paper", PaperModel), ("decay", DecayModel), ("hit", HitModel)):
        m = make_model(name, 0.2, 0.7)
        assert isinstance(m, cls) and isinstance(m, SensorModel) and m.name == name
    with pytest.raises(MappingError, match="'beam'"):
        make_model("beam")
    with pytest.raises(MappingError, match="sigma_cm"):
        PaperModel(0.0)
    with pytest.raises(MappingError, match="p_hit"):
        DecayModel(0.2, 0.4)
    with pytest.raises(MappingError, match="clamp"):
        HitModel(0.7, 0.6, 0.97)


def test_paper_evidence_is_logit_of_eq5() -> None:
    model = PaperModel(0.2)
    # a sample 0.1 cm from the centre of cell (2, 3, 4) along x
    p = np.array([[1.35, 1.75, 2.25]])
    flat, dq = model.evidence(p, SPEC)
    assert flat.tolist() == [(2 * 10 + 3) * 10 + 4]
    lik = math.exp(-0.01 / 0.08)  # 0.8825
    assert dq[0] / LOGODDS_SCALE == pytest.approx(math.log(lik / (1 - lik)), abs=1e-7)
    # L is clipped at the centre: logit(1 - 1e-6) = 13.8155 nats, not infinity
    _, dq0 = model.evidence(np.array([[1.25, 1.75, 2.25]]), SPEC)
    assert dq0[0] / LOGODDS_SCALE == pytest.approx(logit(1 - L_EPS), abs=1e-6)
    # L < 0.5 beyond sigma * sqrt(2 ln 2) = 0.2355 cm: negative evidence
    _, dq1 = model.evidence(np.array([[1.25 + 0.24, 1.75, 2.25], [1.25 + 0.23, 1.75, 2.25]]), SPEC)
    assert dq1[0] < 0 < dq1[1]


def test_decay_evidence_reaches_neighbours_within_three_sigma() -> None:
    model = DecayModel(0.2, 0.7)
    centre = np.array([[1.25, 1.75, 2.25]])  # centre of cell (2, 3, 4)
    flat, dq = model.evidence(centre, SPEC)
    cells = {tuple(c): int(d) for c, d in zip(SPEC.unravel(flat).tolist(), dq, strict=True)}
    # face neighbours are 0.5 cm away (< 0.6 cm = 3 sigma); edge neighbours 0.707 cm are beyond
    assert len(cells) == 7
    centre_nats = math.log(0.7 / 0.3)
    g = math.exp(-0.25 / 0.08)
    face_p = 0.5 + 0.2 * g
    assert cells[(2, 3, 4)] / LOGODDS_SCALE == pytest.approx(centre_nats, abs=1e-7)
    assert cells[(1, 3, 4)] / LOGODDS_SCALE == pytest.approx(math.log(face_p / (1 - face_p)), abs=1e-7)
    assert all(d > 0 for d in cells.values())


def test_decay_near_a_face_supports_both_cells_and_stays_in_grid() -> None:
    model = DecayModel(0.2, 0.7)
    flat, dq = model.evidence(np.array([[1.0, 1.75, 2.25]]), SPEC)  # on the face between i = 1, 2
    cells = {tuple(c): int(d) for c, d in zip(SPEC.unravel(flat).tolist(), dq, strict=True)}
    assert cells[(1, 3, 4)] == cells[(2, 3, 4)] > 0
    corner_flat, _ = model.evidence(np.array([[0.01, 0.01, 0.01]]), SPEC)
    assert corner_flat.min() >= 0 and corner_flat.max() < SPEC.size


def test_hit_model_clamps_like_octomap_whatever_the_split() -> None:
    model = HitModel(0.7, 0.12, 0.97)
    p = np.repeat(np.array([[2.6, 2.6, 2.6]]), 20, axis=0)
    a = ProbabilisticMap(SPEC, model)
    a.update(p)
    b = ProbabilisticMap(SPEC, model)
    for part in np.array_split(p, 7):
        b.update(part)
    # sequential OctoMap: l = min(l + logit(0.7), logit(0.97)) twenty times
    lq = 0
    for _ in range(20):
        lq = min(lq + model.delta_q, model.clamp_q[1])
    assert a.logodds_q[5, 5, 5] == b.logodds_q[5, 5, 5] == lq == model.clamp_q[1]
    assert a.probability()[5, 5, 5] == pytest.approx(0.97, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.tuples(*[st.floats(0.0, 4.999, allow_nan=False)] * 3), min_size=1, max_size=60),
    st.integers(1, 20),
)
def test_decay_map_splits_are_bit_identical(pts: list[tuple[float, float, float]], step: int) -> None:
    p = np.array(pts)
    a = ProbabilisticMap(SPEC, DecayModel(0.2, 0.7))
    a.update(p)
    b = ProbabilisticMap(SPEC, DecayModel(0.2, 0.7))
    for s in range(0, len(p), step):
        b.update(p[s : s + step])
    np.testing.assert_array_equal(a.logodds_q, b.logodds_q)
    assert a.occupied_flat().tolist() == b.occupied_flat().tolist()
    assert (a.logodds_q >= 0).all()
