"""Tests of mapping.metrics against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.errors import MappingError
from mapping.metrics import chamfer_cm, extent_error_cm, f_score, nearest_distances, score


def test_chamfer_of_single_points_is_their_distance() -> None:
    assert chamfer_cm(np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 3.0, 4.0]])) == pytest.approx(5.0)


def test_chamfer_is_the_mean_of_both_directions() -> None:
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.0]])
    # a -> b: (0 + 1) / 2 = 0.5; b -> a: 0; mean 0.25
    assert chamfer_cm(a, b) == pytest.approx(0.25)
    assert chamfer_cm(b, a) == pytest.approx(0.25)


def test_chamfer_of_an_empty_set_is_infinite() -> None:
    assert math.isinf(chamfer_cm(np.zeros((0, 3)), np.ones((2, 3))))


def test_f_score_hand_computed() -> None:
    pred = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    truth = np.array([[0.0, 0.0, 0.3], [5.0, 0.0, 0.0]])
    f, p, r = f_score(pred, truth, 0.5)
    assert (p, r) == (0.5, 0.5)
    assert f == pytest.approx(0.5)
    f, p, r = f_score(pred, truth, 3.0)  # now (2,0,0)-(5,0,0) = 3 counts both ways
    assert (p, r, f) == (1.0, 1.0, 1.0)


def test_f_score_uses_exact_distances_when_given() -> None:
    pred = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    truth = np.array([[0.0, 0.0, 0.0]])
    _, p, _ = f_score(pred, truth, 0.5, pred_dist_cm=np.array([0.1, 0.2]))
    assert p == 1.0


def test_score_on_a_unit_sphere() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(4000, 3))
    surface = v / np.linalg.norm(v, axis=1, keepdims=True)

    def sdf(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p, axis=1) - 1.0

    cells = np.array([[1.2, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, -0.7]])
    s = score(
        cells,
        surface,
        signed_distance=sdf,
        centroid_cm=np.array([0.0, 0.3, 0.4]),
        true_centroid_cm=np.zeros(3),
        extent_cm=np.array([1.5, 2.5, 2.0]),
        true_extent_cm=np.array([2.0, 2.0, 2.0]),
        removed_cells=4,
    )
    assert s.precision == pytest.approx(2 / 3)  # |sd| = 0.2, 1.0, 0.3
    assert s.centroid_error_cm == pytest.approx(0.5)
    np.testing.assert_allclose(s.extent_error_cm, [0.5, 0.0, -0.5])
    assert s.max_extent_error_cm == pytest.approx(0.5)
    assert s.occupied_cells == 3 and s.removed_cells == 4
    # coverage: surface points within 0.5 of one of the three cells, a few caps of the sphere
    expected = np.mean(nearest_distances(surface, cells) <= 0.5)
    assert s.coverage == pytest.approx(expected)
    assert 0.0 < s.coverage < 0.2
    d = s.to_dict()
    assert d["f@0.5"] == s.f_score[0.5] and d["f@1"] == s.f_score[1.0]


def test_extent_error_sorts_both_sides_largest_first() -> None:
    np.testing.assert_allclose(extent_error_cm([1.0, 3.0, 2.0], [2.5, 1.0, 2.0]), [0.5, 0.0, 0.0])


def test_bad_input_names_the_array() -> None:
    with pytest.raises(MappingError, match="cells_cm has shape"):
        score(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(MappingError, match="surface_cm is empty"):
        score(np.zeros((3, 3)), np.zeros((0, 3)))
    with pytest.raises(MappingError, match="NaN"):
        chamfer_cm(np.array([[np.nan, 0.0, 0.0]]), np.zeros((1, 3)))
    with pytest.raises(MappingError, match="tol_cm"):
        f_score(np.zeros((1, 3)), np.zeros((1, 3)), 0.0)
