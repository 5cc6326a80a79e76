"""Linking the people of successive frames into tracks (per-track smoothing and export).

Online: `Tracker.update` takes one frame's detections and returns a track id per detection; ids
are 0, 1, 2, ... in order of first appearance. `link_tracks` runs a tracker over recorded frames
(how a resumed run rebuilds its tracks: the result depends only on the detections, so re-running it
over all frames gives the same ids as the live run).

Per frame, each live track's body box `(x, y, w, h)` and keypoints are predicted for the frame with
a constant-velocity model from its last two observations (position alone for a track seen once),
which keeps the ids of people crossing each other. The cost of matching a track to a detection is

    (1 - IoU(predicted box, detection box)) + mean_k |predicted_k - detected_k| / s

over the keypoints `k` confident in both (the box centres when there are none), with `s` the mean
of the two boxes' `sqrt(w h)`: 0 for a perfect prediction, about 1.5 and more for a neighbour
standing beside the person. Tracks and detections are paired by the optimal assignment
(`scipy.optimize.linear_sum_assignment`); a pair costing more than `max_cost` is not a match, and an
unmatched detection starts a new track. A track unseen for more than `max_gap` frames ends.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .detection import CONFIDENCE_THRESHOLD, Detection

__all__ = ["DEFAULT_MAX_COST", "DEFAULT_MAX_GAP", "Tracker", "link_tracks"]


def linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`scipy.optimize.linear_sum_assignment` of a (T, D) cost matrix, imported on first use (scipy.optimize
    takes ~0.7 s to import; a single photo never links tracks)."""
    from scipy.optimize import linear_sum_assignment as solve

    return solve(cost)

DEFAULT_MAX_GAP = 10
"""Frames a track may go unseen and still continue."""
DEFAULT_MAX_COST = 1.2
"""Gate on the match cost (dimensionless, see the module docstring)."""
_FORBIDDEN = 1e9  # cost standing in for a gated pair in the assignment


class _Tracks:
    """The live tracks as arrays, T rows: ids (T,), and each track's last two observations:
    frame numbers (T,), body boxes (T, 4) pixels, keypoints (T, K, 2) pixels, confident flags
    (T, K). A track seen once has its observation copied into `prev_*` one frame earlier (zero
    velocity)."""

    def __init__(self, num_keypoints: int):
        self.ids = np.zeros(0, np.int64)
        self.frame, self.prev_frame = np.zeros(0, np.int64), np.zeros(0, np.int64)
        self.box, self.prev_box = np.zeros((0, 4)), np.zeros((0, 4))
        self.xy, self.prev_xy = np.zeros((0, num_keypoints, 2)), np.zeros((0, num_keypoints, 2))
        self.ok, self.prev_ok = np.zeros((0, num_keypoints), bool), np.zeros((0, num_keypoints), bool)

    _FIELDS = ("ids", "frame", "prev_frame", "box", "prev_box", "xy", "prev_xy", "ok", "prev_ok")

    def keep(self, rows: np.ndarray) -> None:
        """Keeps the tracks selected by a (T,) bool mask."""
        for name in self._FIELDS:
            setattr(self, name, getattr(self, name)[rows])

    def observe(self, rows: np.ndarray, frame: int, box: np.ndarray, xy: np.ndarray, ok: np.ndarray) -> None:
        """Records detections (box (M, 4), xy (M, K, 2), ok (M, K)) for the tracks at `rows` (M,)."""
        for name in ("frame", "box", "xy", "ok"):
            getattr(self, "prev_" + name)[rows] = getattr(self, name)[rows]
        self.frame[rows], self.box[rows], self.xy[rows], self.ok[rows] = frame, box, xy, ok

    def add(self, ids: np.ndarray, frame: int, box: np.ndarray, xy: np.ndarray, ok: np.ndarray) -> None:
        """Starts tracks `ids` (M,) from detections (box (M, 4), xy (M, K, 2), ok (M, K))."""
        frames = np.full(len(ids), frame, np.int64)
        new = {"ids": ids, "frame": frames, "prev_frame": frames - 1, "box": box, "prev_box": box, "xy": xy,
               "prev_xy": xy, "ok": ok, "prev_ok": ok}
        for name in self._FIELDS:
            setattr(self, name, np.concatenate([getattr(self, name), new[name]]))

    def predict(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(T, 4) boxes and (T, K, 2) points expected at `frame`, pixels (the confident flags are
        the last observation's). Points confident in both observations move with their own
        velocity, the others with their box centre's."""
        steps = ((frame - self.frame) / (self.frame - self.prev_frame))[:, None]
        box_step = self.box - self.prev_box
        box = self.box + steps * box_step
        box[:, 2:] = np.maximum(box[:, 2:], 1.0)
        centre_step = box_step[:, None, :2] + 0.5 * box_step[:, None, 2:]
        both = (self.ok & self.prev_ok)[..., None]
        xy = self.xy + steps[:, :, None] * np.where(both, self.xy - self.prev_xy, centre_step)
        return box, xy


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, D) IoU of (T, 4) and (D, 4) `(x, y, w, h)` boxes."""
    a0, a1 = a[:, None, :2], a[:, None, :2] + a[:, None, 2:]
    b0, b1 = b[None, :, :2], b[None, :, :2] + b[None, :, 2:]
    extent = np.clip(np.minimum(a1, b1) - np.maximum(a0, b0), 0.0, None)
    inter = extent[..., 0] * extent[..., 1]
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    return inter / union


def _costs(boxes: np.ndarray, xy: np.ndarray, ok: np.ndarray, det_boxes: np.ndarray, det_xy: np.ndarray,
           det_ok: np.ndarray) -> np.ndarray:
    """(T, D) match costs of T predicted tracks (boxes (T, 4), points (T, K, 2), flags (T, K)) and
    D detections (the same shapes with D)."""
    scale = 0.5 * (np.sqrt(boxes[:, 2] * boxes[:, 3])[:, None] + np.sqrt(det_boxes[:, 2] * det_boxes[:, 3])[None, :])
    both = ok[:, None, :] & det_ok[None, :, :]
    count = both.sum(axis=-1)
    diff = xy[:, None] - det_xy[None, :]
    dist = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    mean_dist = (dist * both).sum(axis=-1) / np.maximum(count, 1)
    centre = (boxes[:, :2] + 0.5 * boxes[:, 2:])[:, None] - (det_boxes[:, :2] + 0.5 * det_boxes[:, 2:])[None, :]
    centre_dist = np.sqrt(centre[..., 0] ** 2 + centre[..., 1] ** 2)
    return 1.0 - _iou(boxes, det_boxes) + np.where(count > 0, mean_dist, centre_dist) / scale


class Tracker:
    """Online multi-person tracker; feed it every frame in order, empty ones included."""

    def __init__(self, max_gap: int = DEFAULT_MAX_GAP, max_cost: float = DEFAULT_MAX_COST):
        """
        Args:
            max_gap: a track unseen for more than this many consecutive frames ends (0: a track
                must be seen in every frame).
            max_cost: pairs costing more than this are not matched (see the module docstring).
        """
        if max_gap < 0:
            raise ValueError(f"max_gap must be >= 0, got {max_gap}")
        if not max_cost > 0:
            raise ValueError(f"max_cost must be > 0, got {max_cost}")
        self.max_gap = int(max_gap)
        self.max_cost = float(max_cost)
        self.frame = -1
        """Number of the last frame passed to `update` (0-based; -1 before the first)."""
        self.num_tracks = 0
        """Tracks started so far (the next new track's id)."""
        self._tracks: _Tracks | None = None  # made at the first detection (its keypoint count)
        self._image_size: tuple[int, int] | None = None

    def update(self, detections: list[Detection], image_size: tuple[int, int] | None = None) -> list[int]:
        """Track ids of one frame's detections, in their order (distinct within the frame).

        `image_size` (H, W): where it differs from the previous frame's, every live track ends (the
        frames are not one video: a folder of unrelated photos), so people of different photos are
        never linked (and never smoothed together)."""
        self.frame += 1
        if image_size is not None:
            size = tuple(int(v) for v in image_size)
            if self._image_size is not None and size != self._image_size:
                self._tracks = None
            self._image_size = size
        frame, tracks = self.frame, self._tracks
        if tracks is not None:
            alive = frame - tracks.frame - 1 <= self.max_gap
            if not alive.all():
                tracks.keep(alive)
        if not detections:
            return []
        det_boxes = np.stack([d.body_box for d in detections])
        det_kp = np.stack([d.keypoints for d in detections])
        if tracks is None:
            tracks = self._tracks = _Tracks(det_kp.shape[1])
        elif det_kp.shape[1] != tracks.xy.shape[1]:
            raise ValueError(f"detections with {det_kp.shape[1]} keypoints in a tracker of "
                             f"{tracks.xy.shape[1]}-keypoint detections")
        det_xy, det_ok = det_kp[..., :2], det_kp[..., 2] > CONFIDENCE_THRESHOLD
        ids = np.full(len(detections), -1, np.int64)
        if len(tracks.ids):
            boxes, xy = tracks.predict(frame)
            cost = _costs(boxes, xy, tracks.ok, det_boxes, det_xy, det_ok)
            rows, cols = linear_sum_assignment(np.where(cost > self.max_cost, _FORBIDDEN, cost))
            matched = cost[rows, cols] <= self.max_cost
            rows, cols = rows[matched], cols[matched]
            tracks.observe(rows, frame, det_boxes[cols], det_xy[cols], det_ok[cols])
            ids[cols] = tracks.ids[rows]
        new = np.flatnonzero(ids < 0)
        if len(new):
            ids[new] = self.num_tracks + np.arange(len(new))
            self.num_tracks += len(new)
            tracks.add(ids[new], frame, det_boxes[new], det_xy[new], det_ok[new])
        return ids.tolist()


def link_tracks(frames: list[list[Detection]], max_gap: int = DEFAULT_MAX_GAP,
                max_cost: float = DEFAULT_MAX_COST,
                image_sizes: Sequence[tuple[int, int] | None] | None = None) -> list[list[int]]:
    """Track ids for recorded frames: per frame, a list parallel to its detections. `image_sizes`:
    each frame's (H, W) or None (a change of size ends every track, `Tracker.update`).

    Deterministic, and the same as feeding the frames to one `Tracker` in order."""
    tracker = Tracker(max_gap=max_gap, max_cost=max_cost)
    sizes = image_sizes if image_sizes is not None else [None] * len(frames)
    return [tracker.update(detections, size) for detections, size in zip(frames, sizes)]
