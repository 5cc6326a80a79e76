"""A software mesh renderer: a z-buffered triangle rasteriser in numpy, no OpenGL, display or GPU.

Frames and conventions used throughout:

* **Image frame** (what `render_mesh` and `rasterize` take): x to the right and y down, both in
  pixels, and z = depth along the viewing direction (larger z = farther from the viewer). It is a
  right-handed frame, so a rotation of model coordinates into it keeps outward normals outward.
  The projection is orthographic: depth is interpolated linearly in screen space.
* **Pixel centres**: pixel (i, j) (row i, column j) covers [j, j+1) x [i, i+1) in image x, y and
  is sampled at its centre (j + 0.5, i + 0.5). A pixel is covered by a triangle when its centre
  lies inside the triangle or on its boundary.
* **Model frame** (what `orthographic_view` and `render_views` take): the SMPL-X convention, y up
  and the body facing +z; a viewer in front of the body sits at +z and looks along -z.
* **Colours** are (B, G, R) floats in 0..1 and images are (H, W, 3) uint8 BGR, as in OpenCV.

Both sides of every triangle are drawn (meshes may be open). Shading is Lambert plus ambient with
smooth per-vertex normals, always using the side of the surface that faces the viewer, so back
faces seen through a hole are lit like front faces instead of coming out black.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .camera import UPRIGHT

DEFAULT_COLOR = (0.85, 0.75, 0.65)
"""Default mesh colour, (B, G, R) in 0..1: a light blue."""

DEFAULT_LIGHT_DIR = (-0.3, -0.4, -1.0)
"""Default direction towards the light in the image frame: from the viewer, a little up and left."""

DEFAULT_AMBIENT = 0.35
"""Default ambient share of the intensity; the Lambert term gets the rest (1 - ambient)."""

VIEW_BACKGROUND = (235, 235, 235)
"""Background of `render_views`, (B, G, R) uint8: a light grey."""

_CHUNK = 1 << 19  # candidate pixels handled per vectorised rasterisation step
_INSIDE_EPS = 1e-9  # barycentric slack, so centres exactly on a shared edge are never lost
_AREA_EPS = 1e-12  # twice the screen area, in pixels^2, below which a triangle is degenerate
_NORMAL_EPS = 1e-20  # squared length below which a normal is treated as zero


def render_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    image: np.ndarray | None = None,
    size: tuple[int, int] | None = None,
    camera: str = "image",
    color: Sequence[float] = DEFAULT_COLOR,
    light_dir: Sequence[float] = DEFAULT_LIGHT_DIR,
    ambient: float = DEFAULT_AMBIENT,
    alpha: float = 1.0,
    return_mask: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Draws a shaded mesh over a background image.

    Args:
        vertices: (V, 3) float, vertex positions in the image frame (x right, y down in pixels,
            z = depth, larger = farther); see the module docstring for the pixel convention.
        faces: (F, 3) int, vertex indices of the triangles. Winding does not matter. Degenerate
            (zero-area) triangles and triangles touching non-finite vertices draw nothing.
        image: (H, W, 3) uint8 BGR background, not modified; None for a white background of `size`.
        size: (H, W) of the output in pixels when `image` is None; if both are given, they
            must agree.
        camera: how `vertices` are given; only "image" (already in the image frame) is supported.
        color: (B, G, R) surface colour in 0..1.
        light_dir: (3,) direction from the surface towards a light at infinity, in the image frame.
        ambient: ambient share of the intensity in 0..1; intensity = ambient + (1 - ambient) *
            max(n . light, 0) with n the unit normal on the viewer's side of the surface.
        alpha: opacity in 0..1; covered pixels become alpha * shaded + (1 - alpha) * background.
        return_mask: also return the mask of covered pixels.

    Returns:
        (H, W, 3) uint8 BGR image, or (image, mask) with mask an (H, W) bool array of the pixels
        the mesh covers when `return_mask` is True.

    Raises:
        ValueError: on mis-shaped inputs, out-of-range face indices or parameters, or an unknown
            `camera`.
    """
    if camera != "image":
        raise ValueError(
            f"camera must be 'image' (vertices in image pixel coordinates), got {camera!r}"
        )
    verts = _as_vertices(vertices)
    tri = _as_faces(faces, len(verts))
    background = _background(image, size)
    bgr = _as_vector3(color, "color", normalise=False)
    light = _as_vector3(light_dir, "light_dir", normalise=True)
    _check_unit_interval(ambient, "ambient")
    _check_unit_interval(alpha, "alpha")

    height, width = background.shape[:2]
    planes = _face_planes(verts, tri)
    face_id, _ = _rasterize(verts, tri, planes, (height, width))
    mask = face_id >= 0
    out = background.copy()  # C-contiguous, so the flat view below writes into it
    covered = np.flatnonzero(mask)
    if len(covered):
        rows, cols = np.divmod(covered, width)
        intensity = _shade(
            verts, tri, planes, face_id.ravel()[covered], cols + 0.5, rows + 0.5, light, ambient
        )
        flat = out.reshape(-1, 3)
        blended = alpha * 255.0 * intensity[:, None] * bgr[None, :] + (1.0 - alpha) * flat[covered]
        flat[covered] = np.clip(np.rint(blended), 0, 255).astype(np.uint8)
    return (out, mask) if return_mask else out


def rasterize(
    vertices: np.ndarray, faces: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffers triangles: which triangle is nearest at each pixel centre, and at what depth.

    Args:
        vertices: (V, 3) float, positions in the image frame (see the module docstring).
        faces: (F, 3) int vertex indices.
        size: (H, W) of the image in pixels.

    Returns:
        face_id: (H, W) int64, index into `faces` of the nearest triangle covering each pixel
            centre, -1 where none does. Between triangles at exactly equal depth either may win.
        depth: (H, W) float64, depth of that triangle at the pixel centre, +inf where uncovered.

    Raises:
        ValueError: on mis-shaped inputs, out-of-range face indices or a bad `size`.
    """
    verts = _as_vertices(vertices)
    tri = _as_faces(faces, len(verts))
    shape = _as_size(size)
    return _rasterize(verts, tri, _face_planes(verts, tri), shape)


def orthographic_view(
    vertices: np.ndarray,
    *,
    size: tuple[int, int],
    yaw_deg: float = 0.0,
    pitch_deg: float = 0.0,
    margin: float = 0.1,
) -> np.ndarray:
    """Places a model-frame mesh in the image frame for an orthographic view, fitted to the image.

    The model (y up, facing +z) is rotated right-handedly by `yaw_deg` about its vertical y axis,
    then by `pitch_deg` about the x axis, and seen by a viewer at +z looking along -z. So yaw 0
    is a front view (model +x appears on the image's right); yaw 90 turns the model's +x axis into
    the viewing direction (away from the viewer) and its front to the image's right, a side view
    of the body's right (-x) side; positive pitch tilts the top towards the viewer (a view from
    above). The bounding box of the rotated x, y is scaled uniformly (depth too) and centred so it
    fills the image less `margin` on each side.

    Args:
        vertices: (V, 3) float, V >= 1, positions in the model frame (any unit).
        size: (H, W) of the image in pixels.
        yaw_deg: rotation about the model's vertical axis, degrees.
        pitch_deg: rotation about the horizontal (x) axis after the yaw, degrees.
        margin: free border on each side as a fraction of the image's height and width, in [0, 0.5).

    Returns:
        (V, 3) float64 positions in the image frame: x right and y down in pixels, z = depth in
        pixels from the nearest vertex (0 there, larger = farther).

    Raises:
        ValueError: on mis-shaped or empty `vertices`, a bad `size` or `margin`.
    """
    verts = _as_vertices(vertices, min_count=1)
    shape = _as_size(size)
    _check_margin(margin)
    rotated = _view_rotate(verts, yaw_deg, pitch_deg)
    return _place(rotated, shape, _fit_scale(rotated, shape, margin))


def render_views(
    vertices: np.ndarray,
    faces: np.ndarray,
    views: Sequence[tuple[float, float]] = ((0.0, 0.0), (90.0, 0.0)),
    size: tuple[int, int] = (512, 512),
    color: Sequence[float] = DEFAULT_COLOR,
    margin: float = 0.1,
) -> np.ndarray:
    """Renders several orthographic views of a model-frame mesh side by side, at a common scale.

    Each view is placed as by `orthographic_view`, except that all views share the largest scale
    at which every one of them fits, so that sizes compare between panels.

    Args:
        vertices: (V, 3) float, V >= 1, positions in the model frame (y up, facing +z).
        faces: (F, 3) int vertex indices.
        views: (yaw_deg, pitch_deg) per panel, left to right; the default is front and side.
        size: (H, W) of each panel in pixels.
        color: (B, G, R) surface colour in 0..1.
        margin: free border on each side of each panel, as a fraction of its size, in [0, 0.5).

    Returns:
        (H, W * len(views), 3) uint8 BGR image on a light grey (`VIEW_BACKGROUND`) background.

    Raises:
        ValueError: on mis-shaped inputs, no views, a bad `size` or `margin`.
    """
    verts = _as_vertices(vertices, min_count=1)
    shape = _as_size(size)
    _check_margin(margin)
    if len(views) == 0:
        raise ValueError("views must name at least one (yaw_deg, pitch_deg) pair")
    rotated = [_view_rotate(verts, yaw, pitch) for yaw, pitch in views]
    scale = min(_fit_scale(r, shape, margin) for r in rotated)
    background = np.empty((*shape, 3), np.uint8)
    background[...] = VIEW_BACKGROUND
    panels = [
        render_mesh(_place(r, shape, scale), faces, image=background, color=color) for r in rotated
    ]
    return np.concatenate(panels, axis=1)


# --- rasterisation ---------------------------------------------------------------------------


def _face_planes(verts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Screen-space planes of each triangle: two barycentrics and depth as functions of (x, y).

    Returns (F, 3, 3) float64: planes[f, k] = (a, b, c) with value a * x + b * y + c for
    k = 0, 1 the barycentric weights of the face's first and second vertices and k = 2 the depth.
    Degenerate triangles and those with non-finite vertices get NaN planes.
    """
    p = verts[tri]  # (F, 3 corners, 3 coordinates)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    planes = np.full((len(tri), 3, 3), np.nan)
    with np.errstate(over="ignore", invalid="ignore"):
        edge1, edge2 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
        area2 = edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0]
        ok = np.isfinite(area2) & (np.abs(area2) > _AREA_EPS) & np.isfinite(p).all(axis=(1, 2))
        x, y, z, area2 = x[ok], y[ok], z[ok], area2[ok]
        for k in (0, 1):  # weight of corner k: signed area of the opposite edge with (x, y)
            i, j = (k + 1) % 3, (k + 2) % 3
            ex, ey = x[:, j] - x[:, i], y[:, j] - y[:, i]
            planes[ok, k] = (
                np.stack([-ey, ex, ey * x[:, i] - ex * y[:, i]], axis=1) / area2[:, None]
            )
        w0, w1 = planes[ok, 0], planes[ok, 1]
        dz0, dz1 = (z[:, 0] - z[:, 2])[:, None], (z[:, 1] - z[:, 2])[:, None]
        planes[ok, 2] = dz0 * w0 + dz1 * w1
        planes[ok, 2, 2] += z[:, 2]
    planes[~np.isfinite(planes).all(axis=(1, 2))] = np.nan
    return planes


def _pixel_span(lo: np.ndarray, hi: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """First and last (inclusive) pixel k with centre k + 0.5 in [lo, hi], clipped to the image."""
    first = np.clip(np.ceil(lo - 0.5), 0, count).astype(np.int64)
    last = np.clip(np.floor(hi - 0.5), -1, count - 1).astype(np.int64)
    return first, last


def _rasterize(
    verts: np.ndarray, tri: np.ndarray, planes: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """`rasterize` on validated inputs with precomputed `_face_planes`."""
    height, width = size
    depth = np.full(height * width, np.inf)
    face_id = np.full(height * width, -1, dtype=np.int64)
    drawable = np.flatnonzero(np.isfinite(planes[:, 0, 0]))
    p = verts[tri[drawable]]
    col0, col1 = _pixel_span(p[..., 0].min(axis=1), p[..., 0].max(axis=1), width)
    row0, row1 = _pixel_span(p[..., 1].min(axis=1), p[..., 1].max(axis=1), height)
    ncols = np.maximum(col1 - col0 + 1, 0)
    counts = ncols * np.maximum(row1 - row0 + 1, 0)
    hit = counts > 0
    ids, col0, row0, ncols, counts = drawable[hit], col0[hit], row0[hit], ncols[hit], counts[hit]
    ends = np.cumsum(counts)
    total = int(ends[-1]) if len(ends) else 0
    for start in range(0, total, _CHUNK):
        candidate = np.arange(start, min(start + _CHUNK, total))
        # Which bounding box each candidate lies in, and where in it.
        k = np.searchsorted(ends, candidate, side="right")
        local = candidate - (ends[k] - counts[k])
        row = row0[k] + local // ncols[k]
        col = col0[k] + local % ncols[k]
        _resolve(planes[ids[k]], ids[k], row, col, width, depth, face_id)
    return face_id.reshape(height, width), depth.reshape(height, width)


def _resolve(
    planes: np.ndarray,
    ids: np.ndarray,
    row: np.ndarray,
    col: np.ndarray,
    width: int,
    depth: np.ndarray,
    face_id: np.ndarray,
) -> None:
    """Depth-tests candidate pixels (one per entry of `ids`) into the flat buffers, in place.

    Args:
        planes: (N, 3, 3) `_face_planes` of each candidate's triangle.
        ids: (N,) face index of each candidate.
        row, col: (N,) pixel of each candidate.
        width: image width in pixels.
        depth, face_id: (H * W,) z-buffer and winning face per pixel, updated in place.
    """
    values = _eval_planes(planes, col + 0.5, row + 0.5)
    w0, w1, z = values[:, 0], values[:, 1], values[:, 2]
    inside = (w0 >= -_INSIDE_EPS) & (w1 >= -_INSIDE_EPS) & (w0 + w1 <= 1.0 + _INSIDE_EPS)
    pixel = (row * width + col)[inside]
    z, ids = z[inside], ids[inside]
    np.minimum.at(depth, pixel, z)
    # The z-buffer only decreases, so every pixel this chunk improved gets a winner from this chunk.
    won = z == depth[pixel]
    face_id[pixel[won]] = ids[won]


def _eval_planes(planes: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Values of (N, K, 3) planes at N points (x, y): (N, K) float64."""
    return planes[..., 0] * x[:, None] + planes[..., 1] * y[:, None] + planes[..., 2]


# --- shading ---------------------------------------------------------------------------------


def _shade(
    verts: np.ndarray,
    tri: np.ndarray,
    planes: np.ndarray,
    faces_hit: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    light: np.ndarray,
    ambient: float,
) -> np.ndarray:
    """Lambert + ambient intensity at P pixel centres (x, y), each on triangle `faces_hit`.

    Returns (P,) float64 in [ambient, 1]. The smooth normal is the barycentric blend of vertex
    normals turned to the viewer's side of their triangle, then forced to face the viewer
    (non-positive z); where it vanishes the triangle's own normal is used.
    """
    normal_planes, face_normal = _normal_planes(verts, tri, planes)
    normal = _eval_planes(normal_planes[faces_hit], x, y)
    normal[:, 2] = -np.abs(normal[:, 2])
    length2 = np.einsum("pc,pc->p", normal, normal)
    vanished = ~(length2 > _NORMAL_EPS)
    normal[vanished] = face_normal[faces_hit[vanished]]
    length2[vanished] = 1.0
    cosine = (normal @ light) / np.sqrt(length2)
    return ambient + (1.0 - ambient) * np.maximum(cosine, 0.0)


def _normal_planes(
    verts: np.ndarray, tri: np.ndarray, planes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per triangle, its smooth normal as a function of pixel (x, y), and its own unit normal.

    Both are turned to the viewer's side of the triangle (a back face uses its other side).

    Args:
        verts: (V, 3) image-frame positions.
        tri: (F, 3) vertex indices.
        planes: (F, 3, 3) `_face_planes`.

    Returns:
        normal_planes: (F, 3, 3), row c = (a, b, c0) with normal component c = a * x + b * y + c0,
            the barycentric blend of the corners' vertex normals (not unit length).
        face_normal: (F, 3) unit face normals; zero for triangles without area.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        face_normal = np.cross(
            verts[tri[:, 1]] - verts[tri[:, 0]], verts[tri[:, 2]] - verts[tri[:, 0]]
        )
    face_normal[~np.isfinite(face_normal).all(axis=1)] = 0.0
    toward = np.where(face_normal[:, 2] > 0.0, -1.0, 1.0)  # +z points away from the viewer
    corners = _vertex_normals(face_normal, tri, len(verts))[tri] * toward[:, None, None]
    third = np.array([0.0, 0.0, 1.0]) - planes[:, 0] - planes[:, 1]  # weights sum to one
    weights = np.concatenate([planes[:, :2], third[:, None]], axis=1)  # (F, corner, coefficient)
    normal_planes = np.einsum("fkc,fkq->fcq", corners, weights)
    return normal_planes, _unit(face_normal * toward[:, None])


def _vertex_normals(face_normal: np.ndarray, tri: np.ndarray, num_vertices: int) -> np.ndarray:
    """(V, 3) unit vertex normals: sums of the (F, 3) area-weighted face normals around each."""
    summed = np.stack(
        [
            np.bincount(tri.ravel(), np.repeat(face_normal[:, c], 3), minlength=num_vertices)
            for c in range(3)
        ],
        axis=1,
    )
    return _unit(summed)


def _unit(vectors: np.ndarray) -> np.ndarray:
    """(N, 3) vectors scaled to unit length; zero where too short to normalise."""
    length = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length**2 > _NORMAL_EPS)


# --- view placement --------------------------------------------------------------------------


def _view_rotate(verts: np.ndarray, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Model-frame (V, 3) positions rotated for the view and turned into image axes, unscaled.

    Returns (V, 3): x right, y down, z along the viewing direction (model -z after rotation).
    """
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    rot_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rot_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    return verts @ (UPRIGHT @ rot_pitch @ rot_yaw).T  # UPRIGHT: y up -> y down, towards the viewer -> smaller depth


def _fit_scale(rotated: np.ndarray, size: tuple[int, int], margin: float) -> float:
    """Pixels per model unit at which the x, y bounding box of `rotated` fits `size` less margin."""
    extent = rotated[:, :2].max(axis=0) - rotated[:, :2].min(axis=0)  # (width, height)
    room = np.array([size[1], size[0]], dtype=np.float64) * (1.0 - 2.0 * margin)
    fits = extent > 0
    return float(np.min(room[fits] / extent[fits])) if fits.any() else 1.0


def _place(rotated: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """Scales `rotated` about its box centre onto the image centre; depth 0 at the nearest point."""
    lo, hi = rotated.min(axis=0), rotated.max(axis=0)
    placed = scale * (rotated - (lo + hi) / 2.0)
    placed[:, 0] += size[1] / 2.0
    placed[:, 1] += size[0] / 2.0
    placed[:, 2] = scale * (rotated[:, 2] - lo[2])
    return placed


# --- input checks ----------------------------------------------------------------------------


def _as_vertices(vertices: np.ndarray, min_count: int = 0) -> np.ndarray:
    """`vertices` as a (V, 3) float64 array (no copy if already one), or ValueError."""
    verts = np.asarray(vertices, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < min_count:
        raise ValueError(
            f"vertices must have shape (V, 3) with V >= {min_count}, got {verts.shape}"
        )
    return verts


def _as_faces(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(F, 3) int64 `faces` with indices in [0, num_vertices), or ValueError."""
    tri = np.asarray(faces)
    if tri.size == 0:
        return np.zeros((0, 3), np.int64)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise ValueError(
            f"faces must be an integer array of shape (F, 3), got {tri.dtype} {tri.shape}"
        )
    if tri.min() < 0 or tri.max() >= num_vertices:
        raise ValueError(
            f"face indices must lie in [0, {num_vertices}), got [{tri.min()}, {tri.max()}]"
        )
    return tri.astype(np.int64, copy=False)


def _as_size(size: tuple[int, int]) -> tuple[int, int]:
    """(H, W) as positive Python ints, or ValueError."""
    if len(size) != 2 or any(int(s) != s or s < 1 for s in size):
        raise ValueError(f"size must be (H, W) positive integers, got {size!r}")
    return int(size[0]), int(size[1])


def _background(image: np.ndarray | None, size: tuple[int, int] | None) -> np.ndarray:
    """The (H, W, 3) uint8 background: `image`, or white of `size`; ValueError if they disagree."""
    if image is None:
        if size is None:
            raise ValueError("give either image (H, W, 3) uint8 or size (H, W)")
        return np.full((*_as_size(size), 3), 255, np.uint8)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 BGR, got {image.dtype} {image.shape}")
    if size is not None and _as_size(size) != image.shape[:2]:
        raise ValueError(f"size {tuple(size)} does not match image shape {image.shape[:2]}")
    return image


def _as_vector3(values: Sequence[float], name: str, *, normalise: bool) -> np.ndarray:
    """(3,) float64 from `values`: a unit direction if `normalise`, else a colour in [0, 1]."""
    vec = np.asarray(values, dtype=np.float64)
    if vec.shape != (3,) or not np.isfinite(vec).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {values!r}")
    if normalise:
        length = np.linalg.norm(vec)
        if length == 0:
            raise ValueError(f"{name} must not be the zero vector")
        return vec / length
    if vec.min() < 0 or vec.max() > 1:
        raise ValueError(f"{name} must lie in 0..1 per channel, got {values!r}")
    return vec


def _check_unit_interval(value: float, name: str) -> None:
    """ValueError unless 0 <= value <= 1."""
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")


def _check_margin(margin: float) -> None:
    """ValueError unless 0 <= margin < 0.5."""
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin must lie in [0, 0.5), got {margin!r}")
