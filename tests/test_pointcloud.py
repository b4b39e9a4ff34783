"""Tests of PLY writing and point-cloud reading (PLY ascii / binary_little_endian, .npy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapping.errors import MappingError
from mapping.pointcloud import read_cloud, write_ply


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path: Path, binary: bool) -> None:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-40, 40, (257, 3))
    prob = rng.uniform(0.7, 1.0, 257)
    path = tmp_path / "cloud.ply"
    write_ply(path, xyz, prob, binary=binary)
    head = path.read_bytes()[:200].decode("ascii", errors="replace")
    assert head.startswith("ply\n")
    assert ("binary_little_endian" in head) == binary
    assert "element vertex 257" in head and "property float probability" in head
    np.testing.assert_allclose(read_cloud(path), xyz, rtol=1e-6, atol=1e-5)
    assert not list(tmp_path.glob("*.tmp"))


def test_ply_without_probability_and_empty(tmp_path: Path) -> None:
    write_ply(tmp_path / "a.ply", np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_allclose(read_cloud(tmp_path / "a.ply"), [[1, 2, 3]])
    write_ply(tmp_path / "e.ply", np.empty((0, 3)), np.empty(0))
    assert read_cloud(tmp_path / "e.ply").shape == (0, 3)
    with pytest.raises(MappingError, match="shape"):
        write_ply(tmp_path / "b.ply", np.zeros((3, 2)))


def test_read_foreign_ply_with_other_properties_and_faces(tmp_path: Path) -> None:
    # a camera-style binary cloud: double x y z, colours, a normal, then a face element
    dtype = np.dtype(
        [
            ("x", "<f8"),
            ("nx", "<f4"),
            ("y", "<f8"),
            ("z", "<f8"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ]
    )
    rec = np.zeros(3, dtype=dtype)
    rec["x"], rec["y"], rec["z"] = [1, 2, 3], [4, 5, 6], [7, 8, 9]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment from a depth camera\n"
        "element vertex 3\nproperty double x\nproperty float nx\nproperty double y\n"
        "property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    path = tmp_path / "cam.ply"
    path.write_bytes(header.encode() + rec.tobytes() + bytes([3]) + np.arange(3, dtype="<i4").tobytes())
    np.testing.assert_allclose(read_cloud(path), [[1, 4, 7], [2, 5, 8], [3, 6, 9]])
    ascii_path = tmp_path / "cam_ascii.ply"
    ascii_path.write_text(
        "ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float z\r\nproperty float y\r\n"
        "property float x\r\nproperty uchar intensity\r\nend_header\r\n3 2 1 255\r\n6 5 4 0\r\n"
    )
    np.testing.assert_allclose(read_cloud(ascii_path), [[1, 2, 3], [4, 5, 6]])


def test_read_npy(tmp_path: Path) -> None:
    a = np.arange(12, dtype=np.float32).reshape(4, 3)
    np.save(tmp_path / "c.npy", a)
    out = read_cloud(tmp_path / "c.npy")
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, a)
    np.save(tmp_path / "bad.npy", np.zeros((4, 2)))
    with pytest.raises(MappingError, match=r"\(N, 3\)"):
        read_cloud(tmp_path / "bad.npy")


@pytest.mark.parametrize(
    "content, message",
    [
        (b"hello", "not a PLY"),
        (
            b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n",
            "binary_big_endian",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            "no z property",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n1 2 3\n",
            "vertex lines",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n1 abc 3\n",
            "non-numeric",
        ),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n" + bytes(12),
            "truncated",
        ),
        (b"ply\nformat ascii 1.0\nelement vertex many\nend_header\n", "element count"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\n", "end_header"),
    ],
)
def test_bad_ply_files_raise_clear_errors(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(MappingError, match=message) as info:
        read_cloud(path)
    assert "bad.ply" in str(info.value)


def test_missing_file_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match="does not exist"):
        read_cloud(tmp_path / "nope.ply")
    (tmp_path / "c.xyz").write_text("1 2 3\n")
    with pytest.raises(MappingError, match=r"expected \.ply or \.npy"):
        read_cloud(tmp_path / "c.xyz")


def test_written_files_get_the_usual_permissions(tmp_path: Path) -> None:
    import os
    import stat

    from mapping.pointcloud import atomic_write_bytes

    old = os.umask(0o027)
    try:
        out = tmp_path / "x.bin"
        atomic_write_bytes(out, b"abc")
        assert stat.S_IMODE(out.stat().st_mode) == 0o640
        assert os.umask(0o027) == 0o027  # the process umask is left as it was
    finally:
        os.umask(old)
    assert out.read_bytes() == b"abc"
