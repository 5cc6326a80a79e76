"""Writes meshes (OBJ, GLB, PLY through trimesh) and PNG images, each atomically.

Every writer builds the whole file in a temporary file next to the destination and then moves it
into place with `os.replace`, so a reader never sees a half-written file and a failed write leaves
any earlier file untouched. Meshes are written with `process=False`: vertex order and faces are
kept exactly as given (no merging, no reordering), so per-vertex data stays aligned.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    import trimesh

from .atomic_files import OutputWriteError as OutputWriteError  # re-exported: the writers raise it
from .atomic_files import atomic_write

MESH_SUFFIXES = (".obj", ".glb", ".ply")
"""File suffixes `write_mesh` understands (case-insensitive)."""



def write_obj(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Writes a Wavefront OBJ with vertex positions and triangles only (8 decimal places).

    Every vertex is written, in order, even one in no face; note that trimesh's OBJ reader drops
    such vertices unless loaded with `maintain_order=True`.

    Args:
        path: destination file; its directory must exist.
        vertices: (V, 3) float positions, in whatever frame and unit the caller uses.
        faces: (F, 3) int vertex indices (0-based here, 1-based in the file).

    Raises:
        ValueError: on mis-shaped or non-finite vertices or out-of-range faces.
        OutputWriteError: if the file cannot be written.
    """
    import trimesh.exchange.obj

    mesh = _trimesh(vertices, faces)
    text = trimesh.exchange.obj.export_obj(
        mesh, include_normals=False, include_color=False, include_texture=False
    )
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def write_glb(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    color: np.ndarray | None = None,
) -> None:
    """Writes a binary glTF (GLB) mesh; positions are stored as float32, as glTF requires.

    Args:
        path: destination file; its directory must exist.
        vertices: (V, 3) float positions (glTF expects metres, y up).
        faces: (F, 3) int vertex indices.
        color: None for no colour, or vertex colours as floats in 0..1 in **RGB(A)** order (the
            glTF convention, unlike the BGR of `fmocap_jax.geometry.render`): (3,) or (4,) for one colour
            for every vertex, or (V, 3) / (V, 4) per vertex.

    Raises:
        ValueError: on mis-shaped or non-finite vertices, out-of-range faces or a bad `color`.
        OutputWriteError: if the file cannot be written.
    """
    mesh = _trimesh(
        vertices,
        faces,
        vertex_colors=None if color is None else _vertex_colors(color, len(vertices)),
    )
    _write_export(path, mesh, "glb")


def write_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Writes a binary PLY mesh: vertex positions (float32, as trimesh stores them) and triangles.

    Args:
        path: destination file; its directory must exist.
        vertices: (V, 3) float positions.
        faces: (F, 3) int vertex indices.

    Raises:
        ValueError: on mis-shaped or non-finite vertices or out-of-range faces.
        OutputWriteError: if the file cannot be written.
    """
    _write_export(path, _trimesh(vertices, faces), "ply")


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Writes a mesh in the format its suffix names: .obj, .glb or .ply (case-insensitive).

    Args:
        path: destination file; its directory must exist.
        vertices: (V, 3) float positions.
        faces: (F, 3) int vertex indices.

    Raises:
        ValueError: for any other suffix, mis-shaped inputs or out-of-range faces.
        OutputWriteError: if the file cannot be written.
    """
    writers = {".obj": write_obj, ".glb": write_glb, ".ply": write_ply}
    suffix = Path(path).suffix.lower()
    if suffix not in writers:
        raise ValueError(
            f"cannot write mesh {os.fspath(path)!r}: "
            f"suffix must be one of {', '.join(MESH_SUFFIXES)}"
        )
    writers[suffix](path, vertices, faces)


def write_png(path: str | os.PathLike, image_bgr: np.ndarray) -> None:
    """Writes an image as PNG with OpenCV.

    Args:
        path: destination file, conventionally ending in .png; its directory must exist.
        image_bgr: (H, W, 3) uint8 BGR (OpenCV order) or (H, W) uint8 grey image.

    Raises:
        ValueError: if the image is not (H, W) or (H, W, 3) uint8.
        OutputWriteError: if the file cannot be written.
    """
    image = np.asarray(image_bgr)
    if image.dtype != np.uint8 or not (
        image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)
    ):
        raise ValueError(
            f"image must be (H, W) or (H, W, 3) uint8, got {image.dtype} {image.shape}"
        )

    def encode(tmp: str) -> None:
        ok, data = cv2.imencode(".png", image)
        if not ok:
            raise OSError("OpenCV could not encode the image as PNG")
        Path(tmp).write_bytes(data.tobytes())

    atomic_write(path, encode)


def _trimesh(
    vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None = None
) -> trimesh.Trimesh:
    """A `trimesh.Trimesh` of validated inputs with `process=False` (order kept exactly)."""
    import trimesh  # here, not at the top: ~1 s of imports (networkx) that a run without meshes skips

    verts = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or not np.isfinite(verts).all():
        raise ValueError(f"vertices must be a finite (V, 3) array, got shape {verts.shape}")
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise ValueError(f"faces must be an integer (F, 3) array, got {tri.dtype} {tri.shape}")
    if tri.size and (tri.min() < 0 or tri.max() >= len(verts)):
        raise ValueError(
            f"face indices must lie in [0, {len(verts)}), got [{tri.min()}, {tri.max()}]"
        )
    return trimesh.Trimesh(
        vertices=verts, faces=tri.astype(np.int64), vertex_colors=vertex_colors, process=False
    )


def _vertex_colors(color: np.ndarray, num_vertices: int) -> np.ndarray:
    """(V, 4) uint8 RGBA vertex colours from one or per-vertex RGB(A) in 0..1, or ValueError."""
    rgba = np.asarray(color, dtype=np.float64)
    if rgba.ndim == 1:
        rgba = np.broadcast_to(rgba, (num_vertices, len(rgba)))
    if (
        rgba.shape not in ((num_vertices, 3), (num_vertices, 4))
        or not (rgba >= 0).all()
        or not (rgba <= 1).all()
    ):
        raise ValueError(
            "color must be RGB(A) in 0..1 of shape (3,), (4,), (V, 3) or (V, 4), "
            f"got {np.shape(color)}"
        )
    if rgba.shape[1] == 3:
        rgba = np.concatenate([rgba, np.ones((num_vertices, 1))], axis=1)
    return np.rint(255.0 * rgba).astype(np.uint8)


def _write_export(path: str | os.PathLike, mesh: trimesh.Trimesh, file_type: str) -> None:
    """Atomically writes `mesh.export(file_type=...)` (bytes) to `path`."""
    data = mesh.export(file_type=file_type)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))
