"""Tests of the mesh and PNG writers: round trips through trimesh / OpenCV, atomicity and errors."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import trimesh

from fmocap_jax.files import mesh_export
from fmocap_jax.errors import FmocapError


@pytest.fixture()
def mesh() -> tuple[np.ndarray, np.ndarray]:
    """An icosphere with shuffled vertex order and off-unit coordinates: order and values matter."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(1)
    order = rng.permutation(len(sphere.vertices))
    inverse = np.argsort(order)
    vertices = sphere.vertices[order] * np.array([0.31, 1.7, 0.45]) + np.array([0.02, -0.9, 2.5])
    return vertices, inverse[sphere.faces]


def _load(path) -> trimesh.Trimesh:
    """Reads a mesh back without processing; OBJ with maintain_order so no vertex is dropped."""
    extra = {"maintain_order": True} if str(path).lower().endswith(".obj") else {}
    return trimesh.load(path, process=False, force="mesh", **extra)


@pytest.mark.parametrize("suffix", [".obj", ".glb", ".ply", ".OBJ"])
def test_write_mesh_round_trip(tmp_path, mesh, suffix):
    vertices, faces = mesh
    path = tmp_path / f"body{suffix}"
    mesh_export.write_mesh(path, vertices, faces)
    loaded = _load(path)
    np.testing.assert_allclose(loaded.vertices, vertices.astype(np.float32), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(loaded.faces, faces)


@pytest.mark.parametrize(
    "writer", [mesh_export.write_obj, mesh_export.write_glb, mesh_export.write_ply]
)
def test_writers_keep_duplicate_and_unreferenced_vertices(tmp_path, writer):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [5, 5, 5]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 3, 2]])  # vertex 3 duplicates 1; vertex 4 is in no face
    suffix = {
        mesh_export.write_obj: ".obj",
        mesh_export.write_glb: ".glb",
        mesh_export.write_ply: ".ply",
    }[writer]
    path = tmp_path / f"m{suffix}"
    writer(path, vertices, faces)
    loaded = _load(path)
    np.testing.assert_array_equal(loaded.vertices, vertices)
    np.testing.assert_array_equal(loaded.faces, faces)


def test_write_glb_colours(tmp_path, mesh):
    vertices, faces = mesh
    mesh_export.write_glb(tmp_path / "one.glb", vertices, faces, color=(1.0, 0.5, 0.0))
    loaded = _load(tmp_path / "one.glb")
    np.testing.assert_array_equal(
        loaded.visual.vertex_colors, np.tile([255, 128, 0, 255], (len(vertices), 1))
    )
    per_vertex = np.random.default_rng(2).random((len(vertices), 4))
    mesh_export.write_glb(tmp_path / "each.glb", vertices, faces, color=per_vertex)
    loaded = _load(tmp_path / "each.glb")
    np.testing.assert_array_equal(
        loaded.visual.vertex_colors, np.rint(255 * per_vertex).astype(np.uint8)
    )


@pytest.mark.parametrize("color", [(1.0, 0.0), (0.0, 0.0, 1.5), np.zeros((3, 3))])
def test_write_glb_bad_colour(tmp_path, mesh, color):
    with pytest.raises(ValueError, match="color"):
        mesh_export.write_glb(tmp_path / "m.glb", *mesh, color=color)


def test_bad_suffix_is_one_line_value_error(tmp_path, mesh):
    path = tmp_path / "body.stl"
    with pytest.raises(ValueError, match=r"\.obj, \.glb, \.ply") as info:
        mesh_export.write_mesh(path, *mesh)
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("vertices", "faces"),
    [
        (np.zeros((3, 2)), np.array([[0, 1, 2]])),
        (np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), np.array([[0, 1, 2]])),
        (np.eye(3), np.array([[0, 1, 3]])),
        (np.eye(3), np.array([[0.0, 1.0, 2.0]])),
    ],
)
def test_bad_mesh_raises_value_error(tmp_path, vertices, faces):
    with pytest.raises(ValueError):
        mesh_export.write_obj(tmp_path / "m.obj", vertices, faces)
    assert list(tmp_path.iterdir()) == []


def test_write_replaces_existing_file_and_leaves_no_temporaries(tmp_path, mesh):
    path = tmp_path / "body.obj"
    path.write_text("old")
    mesh_export.write_obj(path, *mesh)
    assert path.read_text().count("\nv ") == len(mesh[0])
    assert [p.name for p in tmp_path.iterdir()] == ["body.obj"]


def test_failed_write_keeps_old_file(tmp_path, mesh, monkeypatch):
    path = tmp_path / "body.ply"
    path.write_bytes(b"old")

    def failing_replace(src, dst):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(mesh_export.os, "replace", failing_replace)
    with pytest.raises(mesh_export.OutputWriteError, match="Permission denied"):
        mesh_export.write_ply(path, *mesh)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["body.ply"]


def test_written_file_mode_follows_umask(tmp_path, mesh):
    old = os.umask(0o022)
    try:
        mesh_export.write_glb(tmp_path / "m.glb", *mesh)
        mesh_export.write_png(tmp_path / "m.png", np.zeros((2, 2, 3), np.uint8))
    finally:
        os.umask(old)
    assert (tmp_path / "m.glb").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "m.png").stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("shape", [(7, 9, 3), (7, 9)])
def test_write_png_round_trip(tmp_path, shape):
    image = np.random.default_rng(3).integers(0, 256, size=shape, dtype=np.uint8)
    path = tmp_path / "frame.png"
    mesh_export.write_png(path, image)
    np.testing.assert_array_equal(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), image)
    assert [p.name for p in tmp_path.iterdir()] == ["frame.png"]


def test_write_png_missing_directory_is_one_line_os_error(tmp_path):
    path = tmp_path / "missing" / "frame.png"
    with pytest.raises(OSError) as info:
        mesh_export.write_png(path, np.zeros((4, 4, 3), np.uint8))
    assert isinstance(info.value, mesh_export.OutputWriteError) and isinstance(
        info.value, FmocapError
    )
    message = str(info.value)
    assert "\n" not in message and str(path) in message and "No such file" in message


@pytest.mark.parametrize(
    "image", [np.zeros((4, 4, 3), np.float32), np.zeros((4, 4, 4), np.uint8), np.zeros(4, np.uint8)]
)
def test_write_png_bad_image(tmp_path, image):
    with pytest.raises(ValueError, match="uint8"):
        mesh_export.write_png(tmp_path / "x.png", image)
