"""The meshes drawn over a camera frame fast enough for live video (`fmocap live`'s panel image).

`pipeline.overlay.overlay_frame` z-buffers every pixel (~0.15-0.2 s a 640 x 480 frame here): too slow
for a live page. `quick_overlay` paints instead, far to near, with a few dozen OpenCV polygon fills
and one scatter of pixels per depth slab.
"""

from __future__ import annotations

import numpy as np

from .scene import track_colour

__all__ = ["quick_overlay"]

LIGHT_DIR = np.array([-0.3, -0.4, -1.0]) / np.linalg.norm([-0.3, -0.4, -1.0])
"""Towards the light, image frame (as `geometry/render.py`'s default): from the viewer, up left."""
AMBIENT = 0.35
SHADES = 12
SLABS = 12
SUBPIXEL_BITS = 2
POINT_EXTENT = 3.0
"""Triangles within a box this wide and high (pixels) are set as pixels at points at most 0.75
pixels apart (`_DOT_WEIGHTS`), not filled: most of a person's are, at the panel's size."""
_DOT_WEIGHTS = np.array([(i, j, 4 - i - j) for i in range(5) for j in range(5 - i)], np.float32) / 4.0
"""Barycentric weights of the 15 points of a triangle's grid in quarters (corners included)."""


def quick_overlay(image_bgr: np.ndarray, people, faces: np.ndarray, alpha: float = 0.85) -> np.ndarray:
    """The meshes drawn over a frame: the faces turned to the camera, flat-shaded (Lambert +
    ambient, `SHADES` levels), each person in its track's colour (`scene.track_colour`), painted far
    to near in `SLABS` depth slabs. In a slab, the triangles larger than `POINT_EXTENT` are filled
    by OpenCV, one call per shade (a fill costs ~1 us a triangle), and the smaller ones (most, at the
    panel's size) are set as 15 pixels each in one scatter. An approximation of
    `overlay.overlay_frame`: where two surfaces overlap within one slab the order can be wrong by a
    slab's depth, and the outline can be half a pixel wider. About 16 ms for one person on a 400 x
    300 frame on this project's CPU (`overlay_frame`: ~150 ms at 640 x 480).

    Args:
      image_bgr: (H, W, 3) uint8 frame (not modified).
      people: `(track id or None, (V, 3) image-frame vertices)` each.
      faces: (F, 3) triangle indices.
    """
    import cv2

    out = image_bgr.copy()
    height, width = image_bgr.shape[:2]
    vertices = [np.asarray(v, np.float32) for _, v in people]
    if not vertices:
        return out
    xs, ys = np.concatenate(vertices)[:, :2].T
    x0, y0 = np.clip(np.floor([xs.min(), ys.min()]).astype(int), 0, [width, height])
    x1, y1 = np.clip(np.ceil([xs.max(), ys.max()]).astype(int) + 1, 0, [width, height])
    if x1 <= x0 or y1 <= y0:
        return out
    # drawn in the meshes' bounding box only
    offset = np.array([x0, y0], np.float32)
    light = LIGHT_DIR.astype(np.float32)
    parts = []  # per person: corners (T, 3, 2) fill points, (T,) depth, shade key, small
    for c, v in enumerate(vertices):
        tri = v[faces]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        normal_z = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # also twice the signed 2D area
        keep = normal_z < -1e-12  # turned to the camera
        tri, e1, e2 = tri[keep], e1[keep], e2[keep]
        normal = np.cross(e1, e2)
        lambert = np.abs(normal @ light) / np.sqrt(np.einsum("fi,fi->f", normal, normal))
        shade = np.minimum(((AMBIENT + (1 - AMBIENT) * lambert) * SHADES).astype(np.int32), SHADES - 1)
        d1, d2 = e1[:, :2], e2[:, :2]  # the 2D box of a triangle: its corners relative to the first
        extent = (np.maximum(np.maximum(d1, d2), 0.0) - np.minimum(np.minimum(d1, d2), 0.0)).max(axis=1)
        parts.append((tri[:, :, :2] - offset, tri[:, :, 2].sum(axis=1), c * SHADES + shade, extent < POINT_EXTENT))
    corners, depths, keys, small = (np.concatenate(a) for a in zip(*parts))
    if not len(depths):
        return out
    # painted as keys (person * SHADES + shade, + 1; 0: nothing), coloured at the end
    box_height, box_width = y1 - y0, x1 - x0
    painted = np.zeros((box_height, box_width), np.uint16)
    order = np.argsort(-depths, kind="stable")  # far first: a slab is a run of this order
    corners, keys, small = corners[order], keys[order], small[order]
    points = np.round(corners * (1 << SUBPIXEL_BITS)).astype(np.int32)  # fill coordinates, fixed point
    # a small triangle is set as pixels at its `_DOT_WEIGHTS` points (a fill costs ~1 us a triangle)
    tiny = np.flatnonzero(small)
    xy = corners[tiny].transpose(0, 2, 1).reshape(-1, 3) @ _DOT_WEIGHTS.T  # (T * 2, points)
    xy = np.round(xy).astype(np.int32).reshape(len(tiny), 2, -1)
    dots = (np.clip(xy[:, 1], 0, box_height - 1) * box_width
            + np.clip(xy[:, 0], 0, box_width - 1))  # (T, points) flat indices
    dot_keys = (keys[tiny] + 1).astype(np.uint16)[:, None]
    flat = painted.reshape(-1)
    bounds = np.linspace(0, len(order), min(SLABS, len(order)) + 1).astype(int)
    tiny_bounds = np.searchsorted(tiny, bounds)
    for slab in range(len(bounds) - 1):
        rows = bounds[slab] + np.flatnonzero(~small[bounds[slab]:bounds[slab + 1]])
        slab_keys = keys[rows]
        for k in np.unique(slab_keys):
            cv2.fillPoly(painted, points[rows[slab_keys == k]], int(k) + 1, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
        dotted = slice(tiny_bounds[slab], tiny_bounds[slab + 1])
        flat[dots[dotted]] = dot_keys[dotted]
    rgb = np.array([track_colour(t) for t, _ in people], np.float64)[:, ::-1]  # BGR
    lut = rgb[:, None, :] * ((np.arange(SHADES) + 0.5) / SHADES)[None, :, None]
    lut = np.concatenate([np.zeros((1, 3)), lut.reshape(-1, 3)]).round().astype(np.uint8)
    region = out[y0:y1, x0:x1]
    blended = cv2.addWeighted(lut[painted], alpha, region, 1 - alpha, 0.0)
    cv2.copyTo(blended, (painted > 0).view(np.uint8), region)
    return out
