"""Tests of the spherical view: resampling, the shell radius of a known sphere, and its mesh."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.errors import MappingError
from mapping.grid import GridSpec, ProbabilisticMap, to_q
from mapping.sensor_models import PaperModel
from mapping.spherical import angles, shell_mesh, shell_radius, spherical_grid

SPEC = GridSpec((12.5, -17.5, -33.0))
CENTRE = np.array([17.5, 17.5, 17.5])


def ball_map(radius_cm: float, hollow: bool = False) -> ProbabilisticMap:
    """Cells whose centres lie within `radius_cm` of CENTRE (or only near its surface)."""
    m = ProbabilisticMap(SPEC, PaperModel(0.2))
    ijk = np.argwhere(np.ones(SPEC.shape, dtype=bool))
    d = np.linalg.norm(SPEC.cell_centres_ws(ijk) - CENTRE, axis=1)
    keep = d <= radius_cm
    if hollow:
        keep &= d > radius_cm - SPEC.cell_cm * np.sqrt(3)  # a watertight shell
    m.add_logodds(SPEC.flat_index(ijk[keep]), np.full(int(keep.sum()), to_q(3.0)))
    return m


@pytest.mark.parametrize("hollow", [False, True])
def test_shell_of_a_sphere_has_its_radius(hollow: bool) -> None:
    m = ball_map(6.0, hollow)
    np.testing.assert_allclose(m.centroid_ws_cm(), CENTRE, atol=1e-9)
    radius, theta, phi = shell_radius(m.probability(), SPEC, m.centroid_ws_cm(), 0.7)
    assert radius.shape == (36, 72) and theta.shape == (36,) and phi.shape == (72,)
    assert np.isfinite(radius).all()
    # the outermost occupied sample along a ray lies within half a cell diagonal + half a step
    assert np.abs(radius - 6.0).max() <= 0.5 * np.sqrt(3) * SPEC.cell_cm + SPEC.cell_cm / 2
    assert abs(float(np.median(radius)) - 6.0) < 0.3


def test_shell_is_nan_where_nothing_is_hit() -> None:
    m = ProbabilisticMap(SPEC, PaperModel(0.2))
    radius, _, _ = shell_radius(m.probability(), SPEC, m.centroid_ws_cm(), 0.7)
    assert np.isnan(radius).all()
    # a single block of cells straight below (+Z) the centre: only directions near theta = 0 hit
    block = np.argwhere(np.ones((3, 3, 3), dtype=bool)) + np.array([34, 34, 44])
    m.add_logodds(SPEC.flat_index(block), np.full(27, to_q(3.0)))
    radius, theta, _ = shell_radius(m.probability(), SPEC, CENTRE, 0.7)
    hit_rows = np.flatnonzero(np.isfinite(radius).any(axis=1))
    assert hit_rows.size > 0 and theta[hit_rows].max() < 0.3
    assert np.isnan(radius[theta > 0.5]).all()


def test_spherical_grid_shape_and_prior_outside() -> None:
    prob = np.full(SPEC.shape, 0.5)
    g = spherical_grid(prob, SPEC, CENTRE, n_r=10, n_theta=4, n_phi=6)
    assert g.values.shape == (10, 4, 6)
    np.testing.assert_allclose(g.values, 0.5)
    np.testing.assert_allclose(g.r_cm[1] - g.r_cm[0], SPEC.cell_cm / 2)
    theta, phi = angles(4, 6)
    np.testing.assert_allclose(theta, [np.pi / 8, 3 * np.pi / 8, 5 * np.pi / 8, 7 * np.pi / 8])
    assert phi[0] == pytest.approx(np.pi / 6)
    with pytest.raises(MappingError, match="shape"):
        spherical_grid(np.zeros((3, 3, 3)), SPEC, CENTRE)


def test_shell_mesh_of_a_sphere_is_closed_and_outward() -> None:
    theta, phi = angles(12, 24)
    radius = np.full((12, 24), 5.0)
    verts, tris = shell_mesh(radius, theta, phi)
    assert verts.shape == (12 * 24 + 2, 3) and verts.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(verts, axis=1), 5.0, rtol=1e-5)
    assert tris.shape == (2 * 11 * 24 + 2 * 24, 3)
    # closed: every edge is shared by exactly two triangles
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()
    v = verts[tris].astype(np.float64)
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (np.einsum("ij,ij->i", normals, v.mean(axis=1)) > 0).all()


def test_shell_mesh_skips_nan_cells() -> None:
    theta, phi = angles(6, 8)
    radius = np.full((6, 8), 3.0)
    radius[2, 3] = np.nan
    verts, tris = shell_mesh(radius, theta, phi)
    assert verts.shape[0] == 6 * 8 - 1 + 2
    _, full_t = shell_mesh(np.full((6, 8), 3.0), theta, phi)
    assert tris.shape[0] == full_t.shape[0] - 6  # the six triangles around one vertex
    assert tris.max() < verts.shape[0]
    empty_v, empty_t = shell_mesh(np.full((6, 8), np.nan), theta, phi)
    assert empty_v.shape == (0, 3) and empty_t.shape == (0, 3)
    with pytest.raises(MappingError):
        shell_mesh(np.zeros((2, 2)), theta, phi)
