"""`--render`: the fitted meshes drawn over the input frames, with a side view, streamed to a file.

`overlay_frame` draws every person of a frame in one z-buffered pass of `render.render_mesh` (so
people occlude each other by depth) and, optionally, a side view panel to the right: the same
meshes turned 90 degrees about the image's vertical axis. `FrameWriter` streams the frames to an
MP4 file (moved into place atomically when closed; one size: frames of another size are
`letterbox`ed into the first's) or to a folder of PNG files (each atomic, each at its own size).

Frames: meshes are given in the image frame of `render.py` (x right, y down, pixels; z = depth in
pixels along the viewing direction, larger = farther), as `camera.body_camera_to_image` makes them.
Images are (H, W, 3) uint8 BGR, as in OpenCV.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..files.atomic_files import OutputWriteError
from ..files.mesh_export import write_png
from ..geometry.render import DEFAULT_COLOR, VIEW_BACKGROUND, render_mesh

__all__ = ["FRAME_KINDS", "SIDE_VIEW_MARGIN", "FrameWriter", "letterbox", "overlay_frame", "side_view_vertices"]

FRAME_KINDS = ("mp4", "png")
"""What `FrameWriter` writes: one MP4 file, or a folder of PNG files."""

SIDE_VIEW_MARGIN = 0.05
"""Free border on the left and right of the side view panel, as a fraction of its width."""

Mesh = tuple[np.ndarray, np.ndarray]
"""(vertices (V, 3) image frame, faces (F, 3) int)."""


def _combine(meshes: Sequence[Mesh]) -> tuple[np.ndarray, np.ndarray]:
    """All meshes as one: (sum V, 3) float64 vertices and (sum F, 3) int64 faces (indices offset)."""
    vertices, faces, offset = [], [], 0
    for i, (verts, tri) in enumerate(meshes):
        verts, tri = np.asarray(verts, np.float64), np.asarray(tri)
        if verts.ndim != 2 or verts.shape[1] != 3 or tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"mesh {i}: expected vertices (V, 3) and faces (F, 3), got {verts.shape} and {tri.shape}")
        vertices.append(verts)
        faces.append(tri.astype(np.int64) + offset)
        offset += len(verts)
    return np.concatenate(vertices), np.concatenate(faces)


def side_view_vertices(vertices: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Image-frame vertices turned 90 degrees about the vertical image axis, for the side panel.

    The rotation is about the vertical line through the vertices' centroid: image depth becomes
    the panel's x (farther = to the right; the viewer stands at the image's right, +x, looking
    along -x) and the image's x becomes the depth (larger x = nearer). Heights are kept: y is
    unchanged, so the panel lines up with the frame, unless the turned meshes are too wide for the
    panel, in which case x and y are scaled about the centroid to fit (orthographic, one scale).

    Args:
        vertices: (V, 3) image-frame positions (x right, y down, z depth, pixels), V >= 1.
        size: (H, W) of the panel, pixels.
    Returns:
        (V, 3) float64 positions in the panel's image frame, the centroid at the panel's centre column.
    """
    centre = vertices.mean(axis=0)
    rel = vertices - centre
    turned = np.stack([rel[:, 2], rel[:, 1], -rel[:, 0]], axis=1)  # a proper rotation about y
    width = float(np.ptp(turned[:, 0]))
    room = size[1] * (1.0 - 2.0 * SIDE_VIEW_MARGIN)
    scale = min(1.0, room / width) if width > 0 else 1.0
    return turned * scale + np.array([size[1] / 2.0, centre[1], 0.0])


def overlay_frame(
    image_bgr: np.ndarray,
    meshes: Sequence[Mesh],
    side_view: bool = True,
    alpha: float = 0.85,
    color: Sequence[float] = DEFAULT_COLOR,
) -> np.ndarray:
    """Every person's mesh drawn over a frame, and optionally a side view panel to its right.

    Args:
        image_bgr: (H, W, 3) uint8 BGR frame, not modified.
        meshes: per person `(vertices (V, 3), faces (F, 3))`, vertices in the image frame (x right,
            y down, z depth, pixels; larger z = farther). All are drawn in one z-buffered pass, so
            the nearer person wins where two overlap. An empty list draws nothing.
        side_view: append the side view (`side_view_vertices`), opaque on a plain light grey
            (`render.VIEW_BACKGROUND`) panel of the frame's size.
        alpha: opacity of the meshes over the frame, in [0, 1].
        color: (B, G, R) mesh colour in 0..1.
    Returns:
        (H, W, 3) uint8, or (H, 2 W, 3) with the side view.
    """
    image = np.asarray(image_bgr)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 BGR, got {image.dtype} {image.shape}")
    size = image.shape[:2]
    panel = np.empty_like(image)
    panel[...] = VIEW_BACKGROUND
    if not meshes:
        out = image.copy()
    else:
        vertices, faces = _combine(meshes)
        out = render_mesh(vertices, faces, image=image, alpha=alpha, color=color)
        if side_view:
            panel = render_mesh(side_view_vertices(vertices, size), faces, image=panel, color=color)
    return np.concatenate([out, panel], axis=1) if side_view else out


def letterbox(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`image` scaled to fit `size` with its aspect ratio kept, centred on black bars.

    Args:
        image: (h, w, 3) uint8.
        size: (H, W) of the result, pixels, both >= 1.
    Returns:
        (H, W, 3) uint8: the image resized by `min(H / h, W / w)` (area averaging when it shrinks,
        bilinear when it grows; each side at least 1 pixel), in the middle; the rest black.
    """
    height, width = int(size[0]), int(size[1])
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return np.asarray(image)
    scale = min(height / h, width / w)
    new_h, new_w = min(max(1, round(h * scale)), height), min(max(1, round(w * scale)), width)
    resized = cv2.resize(np.ascontiguousarray(image), (new_w, new_h),
                         interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    out = np.zeros((height, width, 3), np.uint8)
    top, left = (height - new_h) // 2, (width - new_w) // 2
    out[top:top + new_h, left:left + new_w] = resized
    return out


class FrameWriter:
    """Streams (H, W, 3) uint8 BGR frames to an MP4 file or to a folder of PNG files.

    * `kind="mp4"`: `out_path` is the video file. Frames go to a temporary file beside it (same
      suffix, so OpenCV picks the container; codec 'mp4v'), moved onto `out_path` by `close()`:
      until then no file exists at `out_path` (or an earlier one stays untouched). `discard()`, or
      leaving the `with` block by an exception, removes the temporary file.
    * `kind="png"`: `out_path` is a folder; frame i is written to `{i:06d}.png`, each file
      atomically, as it arrives, at its own size.

    The folder (the PNG folder, or the MP4's parent) is created if missing. A video has one size,
    the first frame's: a frame of another size is `letterbox`ed into it (counted in `letterboxed`).
    A video needs at least one frame: closing an MP4 writer that got none raises `ValueError`.
    """

    def __init__(self, out_path: str | os.PathLike, fps: float, kind: str = "mp4"):
        """
        Args:
            out_path: the MP4 file, or the PNG folder.
            fps: frames per second of the video (kept for PNG folders, not written).
            kind: "mp4" or "png".
        """
        if kind not in FRAME_KINDS:
            raise ValueError(f"kind must be one of {', '.join(FRAME_KINDS)}, got {kind!r}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps!r}")
        self.path = Path(out_path)
        self.fps = float(fps)
        self.kind = kind
        self.count = 0
        """Frames written so far."""
        self.frame_shape: tuple[int, ...] | None = None
        """The first frame's shape (an MP4's size)."""
        self.letterboxed = 0
        """Frames of another size than the first, letterboxed into an MP4 (PNGs keep their size)."""
        self.closed = False
        self._video: cv2.VideoWriter | None = None
        # The MP4 being written (unused for PNG folders).
        self._tmp = self.path.parent / f".{self.path.name}.{secrets.token_hex(6)}.tmp{self.path.suffix}"
        folder = self.path if kind == "png" else self.path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputWriteError(f"cannot create {os.fspath(folder)!r}: {err.strerror or err}") from err

    def write(self, frame_bgr: np.ndarray) -> None:
        """Appends one (H, W, 3) uint8 BGR frame."""
        if self.closed:
            raise ValueError(f"{os.fspath(self.path)!r}: the frame writer is closed")
        frame = np.asarray(frame_bgr)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"frame {self.count}: expected (H, W, 3) uint8 BGR, got {frame.dtype} {frame.shape}")
        if self.frame_shape is None:
            self.frame_shape = frame.shape
        elif frame.shape != self.frame_shape and self.kind == "mp4":
            frame = letterbox(frame, self.frame_shape[:2])
            self.letterboxed += 1
        if self.kind == "png":
            write_png(self.path / f"{self.count:06d}.png", frame)
        else:
            if self._video is None:
                self._open_video(frame.shape[1], frame.shape[0])
            self._video.write(np.ascontiguousarray(frame))
        self.count += 1

    def _open_video(self, width: int, height: int) -> None:
        video = cv2.VideoWriter(os.fspath(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
        if not video.isOpened():
            self._remove_tmp()
            raise OutputWriteError(f"cannot write {os.fspath(self.path)!r}: OpenCV could not open an "
                                   f"'mp4v' video writer")
        self._video = video

    def close(self) -> None:
        """Finishes the output; an MP4 is moved onto `out_path` here. Idempotent."""
        if self.closed:
            return
        self.closed = True
        if self.kind == "png":
            return
        if self._video is None:
            raise ValueError(f"{os.fspath(self.path)!r}: no frames were written; a video needs at least one")
        self._video.release()
        try:
            if not self._tmp.is_file() or self._tmp.stat().st_size == 0:
                raise OSError("OpenCV wrote no data")
            os.replace(self._tmp, self.path)
        except OSError as err:
            raise OutputWriteError(f"cannot write {os.fspath(self.path)!r}: {err.strerror or err}") from err
        finally:
            self._remove_tmp()

    def discard(self) -> None:
        """Stops without publishing: the MP4's temporary file is removed (PNGs written stay)."""
        self.closed = True
        if self._video is not None:
            self._video.release()
        self._remove_tmp()

    def _remove_tmp(self) -> None:
        if os.path.lexists(self._tmp):
            os.remove(self._tmp)

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()
