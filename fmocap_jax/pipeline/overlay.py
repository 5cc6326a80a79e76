"""`--render`: the fitted meshes drawn over the input frames, with a side view, streamed to a file.

`overlay_frame` draws every person of a frame in one z-buffered pass of `render.render_mesh` (so
people occlude each other by depth) and, optionally, a side view panel to the right: the same
meshes turned 90 degrees about the image's vertical axis. `FrameWriter` streams the frames to an
MP4 file (moved into place atomically when closed; one size: frames of another size are
`letterbox`ed into the first's) or to a folder of PNG files (each atomic, each at its own size).
`draw_keypoints` (`--render-keypoints`) marks, over a frame, a person's detected keypoints, the
detector's skeleton between them, the fitted model joints that correspond to them and the residual
from each fitted joint to its keypoint; `overlay_frame` draws it on the frame, not on the side view.

Frames: meshes are given in the image frame of `render.py` (x right, y down, pixels; z = depth in
pixels along the viewing direction, larger = farther), as `camera.body_camera_to_image` makes them.
Images are (H, W, 3) uint8 BGR, as in OpenCV.
"""

from __future__ import annotations

import functools
import os
import secrets
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..body import skeleton
from ..files.atomic_files import OutputWriteError
from ..files.mesh_export import write_png
from ..geometry.render import DEFAULT_COLOR, VIEW_BACKGROUND, render_mesh
from ..integration.keypoints import KEYPOINT_PARTS, KeypointSet

__all__ = ["FRAME_KINDS", "KEYPOINT_COLORS", "KEYPOINT_MIN_CONFIDENCE", "SIDE_VIEW_MARGIN", "FrameWriter",
           "draw_keypoints", "keypoint_bones", "keypoint_sides", "letterbox", "overlay_frame", "scene_side_view_vertices",
           "scene_vertices", "side_view_vertices"]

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


SCENE_FOCAL = 1.0
"""`scene_vertices`' nominal focal length, in units of the image's longer side (a 53-degree field of
view across it, about a phone's or a compact camera's): weak-perspective fits know each person's
scale, not the camera's focal length, so the side view's depth gaps scale with this choice; their
order (a larger person in the image is nearer) does not."""


def scene_vertices(vertices: Sequence[np.ndarray], pixels_per_metre: Sequence[float],
                   size: tuple[int, int]) -> list[np.ndarray]:
    """Each person's image-frame vertices placed in one camera frame, metres, at the depth its scale
    gives: a person drawn at `k` image pixels per metre stands at `Z = f / k` (`f` = `SCENE_FOCAL`
    times the image's longer side), each vertex at `((x - cx) / k, (y - cy) / k, Z + z / k)` with
    `(cx, cy)` the image centre (weak perspective about each person's own depth).

    Args:
        vertices: per person (V, 3) image-frame positions (x right, y down, pixels; z depth in
            pixels at the person's own scale).
        pixels_per_metre: per person, its image pixels per metre (`camera.image_pixels_per_metre`), > 0.
        size: (H, W) of the image.
    Returns:
        Per person (V, 3) float64 camera-frame positions (x right, y down, z away), metres.
    """
    if len(vertices) != len(pixels_per_metre):
        raise ValueError(f"{len(vertices)} meshes but {len(pixels_per_metre)} scales")
    focal = SCENE_FOCAL * max(size)
    origin = np.array([size[1] / 2.0, size[0] / 2.0, -focal])
    placed = []
    for v, k in zip(vertices, pixels_per_metre):
        if not (np.isfinite(k) and k > 0):
            raise ValueError(f"pixels per metre must be positive and finite, got {k}")
        placed.append((np.asarray(v, np.float64) - origin) / float(k))
    return placed


def scene_side_view_vertices(points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Camera-frame points (`scene_vertices`, metres) seen from the right for the side panel: depth
    along the panel's x (farther = to the right), height down its y, all of the scene fitted into the
    panel (one orthographic scale, `SIDE_VIEW_MARGIN` free on each side) and centred in it.

    Args:
        points: (V, 3) camera-frame positions, metres, V >= 1.
        size: (H, W) of the panel, pixels.
    Returns:
        (V, 3) float64 positions in the panel's image frame (z: depth from the viewer, pixels).
    """
    centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    rel = points - centre
    turned = np.stack([rel[:, 2], rel[:, 1], -rel[:, 0]], axis=1)  # a proper rotation about y
    extent = np.ptp(turned[:, :2], axis=0)
    room = np.array([size[1], size[0]], np.float64) * (1.0 - 2.0 * SIDE_VIEW_MARGIN)
    scale = float(np.min(np.where(extent > 0, room / np.maximum(extent, 1e-12), np.inf)))
    scale = scale if np.isfinite(scale) else 1.0
    return turned * scale + np.array([size[1] / 2.0, size[0] / 2.0, 0.0])


def overlay_frame(
    image_bgr: np.ndarray,
    meshes: Sequence[Mesh],
    side_view: bool = True,
    alpha: float = 0.85,
    color: Sequence[float] = DEFAULT_COLOR,
    keypoints: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    keypoint_set: KeypointSet | None = None,
    pixels_per_metre: Sequence[float] | None = None,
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
        keypoints: per person `(keypoints (K, 3) (x, y, confidence), joints_xy (J, 2))` in the
            frame's pixels, drawn over the meshes on the frame (not on the side view) by
            `draw_keypoints`; needs `keypoint_set`. Empty: none drawn.
        keypoint_set: the detector's keypoint set of `keypoints`.
        pixels_per_metre: per mesh, its image pixels per metre: the side view then shows the people
            at the depths their scales give (`scene_vertices`, `scene_side_view_vertices`); None:
            every mesh at its own depth, turned about their common centroid (`side_view_vertices`).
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
        if side_view and pixels_per_metre is not None:
            scene = np.concatenate(scene_vertices([m[0] for m in meshes], pixels_per_metre, size))
            panel = render_mesh(scene_side_view_vertices(scene, size), faces, image=panel, color=color)
        elif side_view:
            panel = render_mesh(side_view_vertices(vertices, size), faces, image=panel, color=color)
    if len(keypoints) and keypoint_set is None:
        raise ValueError("drawing keypoints needs their keypoint_set")
    for person_keypoints, joints_xy in keypoints:
        out = draw_keypoints(out, person_keypoints, joints_xy, keypoint_set)
    return np.concatenate([out, panel], axis=1) if side_view else out


# --------------------------------------------------------------------------------------------------
# --render-keypoints: detected keypoints against the fitted joints
# --------------------------------------------------------------------------------------------------

KEYPOINT_MIN_CONFIDENCE = 0.1
"""Keypoints below this detector confidence (or non-finite) are not drawn, nor their bones or residuals."""

KEYPOINT_COLORS: dict[tuple[str, str], tuple[int, int, int]] = {
    ("body", "left"): (0, 140, 255),        # orange
    ("body", "right"): (255, 110, 0),       # blue
    ("body", "centre"): (0, 210, 0),        # green
    ("left_hand", "left"): (0, 240, 255),   # yellow
    ("right_hand", "right"): (255, 240, 0),  # cyan
}
"""BGR colour of a keypoint by (part, the person's side): the person's left warm, right cool, the
midline green; the hands lighter than the arms. A bone takes its ends' colour (the side's where one
end is on the midline, the midline's where they are on opposite sides); a fitted joint's ring and
its residual line take its keypoint's colour."""

# The detectors' own skeletons, by keypoint name (parent first). Hands: OpenPose's and MediaPipe's
# hand order (wrist, then four points per finger from the palm out).
_HAND_BONES = tuple((0 if k == 0 else 1 + 4 * f + k - 1, 1 + 4 * f + k) for f in range(5) for k in range(4))
_BODY25_BONES = (
    ("Neck", "MidHip"), ("Neck", "RShoulder"), ("Neck", "LShoulder"), ("RShoulder", "RElbow"),
    ("RElbow", "RWrist"), ("LShoulder", "LElbow"), ("LElbow", "LWrist"), ("MidHip", "RHip"),
    ("RHip", "RKnee"), ("RKnee", "RAnkle"), ("MidHip", "LHip"), ("LHip", "LKnee"), ("LKnee", "LAnkle"),
    ("Neck", "Nose"), ("Nose", "REye"), ("REye", "REar"), ("Nose", "LEye"), ("LEye", "LEar"),
    ("LAnkle", "LBigToe"), ("LBigToe", "LSmallToe"), ("LAnkle", "LHeel"), ("RAnkle", "RBigToe"),
    ("RBigToe", "RSmallToe"), ("RAnkle", "RHeel"),
)
_MEDIAPIPE_POSE_BONES = tuple(tuple(pair.split("-")) for pair in (
    "nose-left_eye_inner left_eye_inner-left_eye left_eye-left_eye_outer left_eye_outer-left_ear "
    "nose-right_eye_inner right_eye_inner-right_eye right_eye-right_eye_outer right_eye_outer-right_ear "
    "mouth_left-mouth_right left_shoulder-right_shoulder left_shoulder-left_elbow left_elbow-left_wrist "
    "left_wrist-left_pinky left_wrist-left_index left_wrist-left_thumb left_pinky-left_index "
    "right_shoulder-right_elbow right_elbow-right_wrist right_wrist-right_pinky right_wrist-right_index "
    "right_wrist-right_thumb right_pinky-right_index left_shoulder-left_hip right_shoulder-right_hip "
    "left_hip-right_hip left_hip-left_knee left_knee-left_ankle left_ankle-left_heel left_heel-left_foot_index "
    "left_ankle-left_foot_index right_hip-right_knee right_knee-right_ankle right_ankle-right_heel "
    "right_heel-right_foot_index right_ankle-right_foot_index").split())
_SET_BONES = {
    "openpose_body25_hands": (_BODY25_BONES, ("hand_left_", "hand_right_")),
    "mediapipe_holistic": (_MEDIAPIPE_POSE_BONES, ("left_hand_", "right_hand_")),
}
_HAND_POINT_NAMES = ["wrist"] + [f"{f}{k}" for f in ("thumb", "index", "middle", "ring", "pinky") for k in range(1, 5)]


@functools.cache
def keypoint_bones(keypoint_set: KeypointSet) -> tuple[tuple[int, int], ...]:
    """The detector's skeleton: pairs of keypoint indices, the parent end first.

    The two known sets (`openpose_body25_hands`, `mediapipe_holistic`) use the detector's own
    connections (OpenPose's BODY_25 pairs, MediaPipe's pose connections, both hands' 20 bones).
    Another set gets bones from the SMPL-X kinematic tree: each keypoint whose joint is a skeleton
    joint is joined to the keypoint of its nearest ancestor joint that one has (same part first).
    """
    index = {name: k for k, name in enumerate(keypoint_set.keypoint_names)}
    if keypoint_set.name in _SET_BONES:
        body, hand_prefixes = _SET_BONES[keypoint_set.name]
        pairs = [(index[a], index[b]) for a, b in body if a in index and b in index]
        for prefix in hand_prefixes:
            names = [prefix + n for n in _HAND_POINT_NAMES]
            pairs += [(index[names[a]], index[names[b]]) for a, b in _HAND_BONES
                      if names[a] in index and names[b] in index]
        return tuple(pairs)
    pairs = []
    for k, joint in enumerate(keypoint_set.joint_ids):
        if joint is None or joint >= skeleton.NUM_JOINTS:
            continue
        parent = skeleton.PARENTS[joint]
        while parent != -1:
            owners = [o for o, j in enumerate(keypoint_set.joint_ids) if j == parent and o != k]
            if owners:
                same = [o for o in owners if keypoint_set.parts[o] == keypoint_set.parts[k]]
                pairs.append(((same or owners)[0], k))
                break
            parent = skeleton.PARENTS[parent]
    return tuple(pairs)


def _side_of(name: str, part: str) -> str:
    if part in ("left_hand", "right_hand"):
        return part.split("_")[0]
    low = name.lower()
    if low.startswith("left") or (len(name) > 1 and name[0] == "L" and name[1].isupper()):
        return "left"
    if low.startswith("right") or (len(name) > 1 and name[0] == "R" and name[1].isupper()):
        return "right"
    return "centre"


@functools.cache
def keypoint_sides(keypoint_set: KeypointSet) -> tuple[str, ...]:
    """Per keypoint, the person's side it lies on, from its part and name: "left", "right" or
    "centre" (the midline: nose, neck, mid-hip, mouth...)."""
    return tuple(_side_of(n, KEYPOINT_PARTS[p]) for n, p in zip(keypoint_set.keypoint_names, keypoint_set.parts))


def _keypoint_colors(keypoint_set: KeypointSet) -> list[tuple[int, int, int]]:
    return [KEYPOINT_COLORS.get((KEYPOINT_PARTS[p], side), KEYPOINT_COLORS[("body", side)])
            for p, side in zip(keypoint_set.parts, keypoint_sides(keypoint_set))]


_SHIFT = 4  # fractional bits of OpenCV's drawing coordinates
_FAR = 1e6  # coordinates beyond this (pixels) are treated as invalid


def _fixed(point) -> tuple[int, int]:
    """An image-frame point (`render.py`: pixel (i, j) has its centre at x = j + 0.5, y = i + 0.5)
    as OpenCV's fixed-point drawing coordinates (pixel centres at integers)."""
    return int(round((point[0] - 0.5) * (1 << _SHIFT))), int(round((point[1] - 0.5) * (1 << _SHIFT)))


def draw_keypoints(
    image: np.ndarray,
    keypoints: np.ndarray,
    joints_xy: np.ndarray,
    keypoint_set: KeypointSet,
    *,
    min_confidence: float = KEYPOINT_MIN_CONFIDENCE,
) -> np.ndarray:
    """One person's detected keypoints and fitted joints drawn over an image.

    * the detector's skeleton (`keypoint_bones`) as lines between confident keypoints;
    * each confident keypoint as a filled dot, coloured by part and side (`KEYPOINT_COLORS`);
    * the fitted model joint that corresponds to it (`joints_xy[keypoint_set.joint_ids[k]]`; none
      where the set has no counterpart, `joint_ids[k] is None`) as a hollow ring of the same colour,
      and a thin line from the ring to the dot: the fit's residual at that keypoint (none when the
      dot lies inside the ring).

    * each unseen keypoint (confidence exactly 0, the detector's mark for a point it placed but
      did not see: legs behind a table) whose position is given (finite, not the origin, OpenPose's
      "not detected") as a hollow dot of its colour, without bones, ring or residual (the fit gave
      it no weight).

    Other keypoints below `min_confidence`, or with a non-finite (or absurd, beyond 1e6 px) position or
    confidence, are skipped with their bones, rings and residuals; a non-finite joint skips only its
    ring and residual. Sizes follow the image: radii and widths scale with `min(H, W) / 720`
    (at least 1 px; hands' dots and rings a little smaller). Positions are in `render.py`'s image
    frame (pixel (i, j) centred at x = j + 0.5, y = i + 0.5, as the meshes), drawn anti-aliased
    with sub-pixel precision.

    Args:
        image: (H, W, 3) uint8 BGR, not modified.
        keypoints: (K, 3) `(x, y, confidence)`, image pixels, in `keypoint_set` order.
        joints_xy: (J, 2) (or (J, >= 2); extra columns ignored) the fitted model's joints in image
            pixels, J > every joint id of the set (the 127 joints of `smplx_joints`).
        keypoint_set: the detector's keypoint set.
        min_confidence: the confidence a keypoint needs to be drawn.
    Returns:
        (H, W, 3) uint8, a new image of the same size.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 BGR, got {image.dtype} {image.shape}")
    keypoints = np.asarray(keypoints, np.float64)
    k = keypoint_set.num_keypoints
    if keypoints.shape != (k, 3):
        raise ValueError(f"keypoints must be ({k}, 3) for {keypoint_set.name!r}, got {keypoints.shape}")
    joints_xy = np.asarray(joints_xy, np.float64)
    ids = [j for j in keypoint_set.joint_ids if j is not None]
    if joints_xy.ndim != 2 or joints_xy.shape[1] < 2 or (ids and joints_xy.shape[0] <= max(ids)):
        raise ValueError(f"joints_xy must be (J, 2) with J > {max(ids, default=-1)}, got {joints_xy.shape}")
    out = np.ascontiguousarray(image.copy())

    unit = min(image.shape[:2]) / 720.0
    size = lambda r: max(1, int(round(r * unit)))  # noqa: E731
    dot_r = {True: max(2, int(round(5 * unit))), False: max(2, int(round(3.5 * unit)))}  # body / hand
    ring_r = {True: max(3, int(round(8 * unit))), False: max(3, int(round(5.5 * unit)))}
    ring_w, bone_w, residual_w = size(2), size(3), size(1.5)

    xy, conf = keypoints[:, :2], keypoints[:, 2]
    valid = (np.isfinite(keypoints).all(axis=1) & (np.abs(xy) < _FAR).all(axis=1) & (conf >= min_confidence))
    joint_ok = np.isfinite(joints_xy[:, :2]).all(axis=1) & (np.abs(joints_xy[:, :2]) < _FAR).all(axis=1)
    colors = _keypoint_colors(keypoint_set)
    sides = keypoint_sides(keypoint_set)
    is_body = np.asarray(keypoint_set.parts) == 0
    aa = cv2.LINE_AA

    for a, b in keypoint_bones(keypoint_set):
        if valid[a] and valid[b]:
            ends = {sides[a], sides[b]} - {"centre"}
            side = ends.pop() if len(ends) == 1 else "centre"  # left and right: the midline's
            color = (colors[b] if sides[b] == side else colors[a] if sides[a] == side
                     else KEYPOINT_COLORS[("body", "centre")])
            cv2.line(out, _fixed(xy[a]), _fixed(xy[b]), color, bone_w, aa, _SHIFT)
    fitted = [(i, joints_xy[j, :2]) for i, j in enumerate(keypoint_set.joint_ids)
              if j is not None and valid[i] and joint_ok[j]]
    for i, joint in fitted:  # from the ring's edge (the ring stays hollow) to the dot's centre
        gap = xy[i] - joint
        length, radius = float(np.hypot(*gap)), ring_r[bool(is_body[i])]
        if length > radius:
            cv2.line(out, _fixed(joint + gap * (radius / length)), _fixed(xy[i]), colors[i], residual_w, aa, _SHIFT)
    placed = np.isfinite(keypoints).all(axis=1) & (np.abs(xy) < _FAR).all(axis=1) & (xy != 0.0).any(axis=1)
    for i in np.flatnonzero(placed & (conf == 0.0)):
        cv2.circle(out, _fixed(xy[i]), dot_r[bool(is_body[i])] << _SHIFT, colors[i], ring_w, aa, _SHIFT)
    for i in np.flatnonzero(valid):
        cv2.circle(out, _fixed(xy[i]), dot_r[bool(is_body[i])] << _SHIFT, colors[i], -1, aa, _SHIFT)
    for i, joint in fitted:
        cv2.circle(out, _fixed(joint), ring_r[bool(is_body[i])] << _SHIFT, colors[i], ring_w, aa, _SHIFT)
    return out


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
