"""The optional MediaPipe detector (`fmocap run --detector mediapipe`): one person's body and hand
keypoints per image, in `MEDIAPIPE_HOLISTIC` order.

It runs MediaPipe's legacy `mp.solutions` pose and hands models (mediapipe 0.10.14, the project's
`detect` extra; their model_complexity=1 models ship inside the wheel, so nothing is downloaded).
Pose finds at most one person per image; hands finds up to two hands anywhere in the image. The
hands are then given to the body's wrists:

* Handedness: MediaPipe's hand label assumes a mirrored (selfie) image, so for a normal camera
  image its "Left" is the person's right hand and "Right" the person's left (`unmirrored_side`).
  The label is often wrong on single frames, so it only breaks ties.
* The rule that decides is distance: of the ways to give each detected hand a different body
  side, the one with the smallest sum of pixel distances between each hand's wrist landmark and
  the pose's wrist of its side wins (ties: the one that agrees with more un-mirrored labels). It
  keeps hands and body consistent even where the pose itself swaps left and right (a person seen
  from behind). A hand whose wrist lies more than `MAX_WRIST_GAP` hand sizes from its pose wrist
  is dropped as not this person's.

Confidences: pose landmarks carry their visibility, detected hand landmarks 1, missing hands 0.
`holistic_keypoints` is that mapping on plain arrays, usable without mediapipe.

Quiet: mediapipe 0.10.14's native code logs through absl before `absl::InitializeLog()`, which goes
straight to the process's stderr whatever GLOG_minloglevel, TF_CPP_MIN_LOG_LEVEL or
`absl.logging.set_verbosity` say (measured), and its protobuf use warns that
`SymbolDatabase.GetPrototype()` is deprecated on every run. So while its graphs are built and run,
file descriptor 2 goes to a temporary file (construction runs each graph once on a blank image, so
their models are opened, and log, inside that window rather than later from MediaPipe's threads),
and afterwards every line but the libraries' known
chatter (`is_native_noise`: absl/glog INFO and WARNING lines, TFLite's "Created TensorFlow Lite
XNNPACK delegate" and absl's "All log messages before absl::InitializeLog()") is written to stderr;
error and fatal lines (`E...`, `F...`) and anything else stay. The protobuf deprecation warning
alone is filtered out of Python's warnings.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import warnings
from collections.abc import Iterator, Sequence

import numpy as np

from ..errors import FmocapError
from ..integration.keypoints import MEDIAPIPE_HOLISTIC
from .detection import Detection, detection_from_keypoints

__all__ = [
    "MAX_WRIST_GAP",
    "MediaPipeDetector",
    "assign_hands",
    "holistic_keypoints",
    "is_native_noise",
    "unmirrored_side",
]

NUM_POSE_LANDMARKS = 33
NUM_HAND_LANDMARKS = 21
POSE_WRISTS = (15, 16)
"""Pose landmark indices of the left and right wrist."""
MAX_WRIST_GAP = 1.5
"""Largest distance between a hand's wrist landmark and its pose wrist, in hand sizes (the larger
side of the bounding box of the hand's landmarks); farther hands are dropped."""
_SIDES = ("left", "right")
_NATIVE_NOISE = re.compile(
    rb"[IW]\d{4} [\d:.]+ +\d+ [^\]\s]+:\d+\] "  # absl / glog INFO and WARNING lines
    rb"|INFO: Created TensorFlow Lite XNNPACK delegate for CPU\."
    rb"|WARNING: All log messages before absl::InitializeLog\(\) is called are written to STDERR")
_PROTOBUF_DEPRECATION = r"SymbolDatabase\.GetPrototype\(\) is deprecated"


def is_native_noise(line: bytes) -> bool:
    """Whether a line MediaPipe's native code wrote to stderr is its routine chatter (absl/glog
    INFO and WARNING lines, TFLite's delegate notice, absl's pre-initialisation notice), not an
    error (`E...` / `F...` lines and anything else are kept)."""
    return _NATIVE_NOISE.match(line.lstrip()) is not None


@contextlib.contextmanager
def _quiet_native_stderr() -> Iterator[None]:
    """Inside the block, file descriptor 2 writes to a temporary file; at its end the lines that
    are not `is_native_noise` go to the real stderr. Without a usable descriptor 2, nothing changes."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            kept = [line for line in captured.read().splitlines(keepends=True) if not is_native_noise(line)]
            if kept:
                os.write(2, b"".join(kept))


def unmirrored_side(label: str) -> str:
    """The person's side (`left` / `right`) of a hand that MediaPipe labels `label` ("Left" /
    "Right", its selfie convention) in a normal, non-mirrored camera image."""
    sides = {"Left": "right", "Right": "left"}
    if label not in sides:
        raise ValueError(f"handedness label must be 'Left' or 'Right', got {label!r}")
    return sides[label]


def assign_hands(hand_points: Sequence[np.ndarray], labels: Sequence[str],
                 pose_wrists: np.ndarray) -> tuple[int | None, int | None]:
    """Which detected hand is the body's left and which its right (module docstring's rule).

    Args:
      hand_points: per detected hand (at most 2), (21, 2) float landmark `(x, y)` in pixels,
        MediaPipe's order (wrist first).
      labels: MediaPipe's handedness label per hand ("Left" / "Right", selfie convention).
      pose_wrists: (2, 2) float, the pose's left and right wrist `(x, y)` in pixels.
    Returns:
      `(left, right)`: an index into `hand_points`, or None where no hand is given to that side.
    """
    if len(hand_points) != len(labels):
        raise ValueError(f"{len(hand_points)} hands but {len(labels)} handedness labels")
    if len(hand_points) > 2:
        raise ValueError(f"at most 2 hands, got {len(hand_points)}")
    points = [np.asarray(p, np.float64).reshape(NUM_HAND_LANDMARKS, 2) for p in hand_points]
    label_sides = [_SIDES.index(unmirrored_side(label)) for label in labels]
    wrists = np.asarray(pose_wrists, np.float64).reshape(2, 2)
    gaps = [np.linalg.norm(wrists - p[0], axis=1) for p in points]  # per hand: (2,) to each wrist
    # Candidates: a side per hand, different sides for two hands.
    candidates = {0: [()], 1: [(0,), (1,)], 2: [(0, 1), (1, 0)]}[len(points)]

    def cost(sides: tuple[int, ...]) -> tuple[float, int]:
        return (sum(gaps[h][s] for h, s in enumerate(sides)),
                sum(s != label_sides[h] for h, s in enumerate(sides)))

    assigned: list[int | None] = [None, None]
    for hand, side in enumerate(min(candidates, key=cost)):
        size = np.ptp(points[hand], axis=0).max()
        if gaps[hand][side] <= MAX_WRIST_GAP * size:
            assigned[side] = hand
    return assigned[0], assigned[1]


def holistic_keypoints(pose: np.ndarray, hands: Sequence[np.ndarray], labels: Sequence[str],
                       image_shape) -> np.ndarray:
    """One person's MediaPipe landmarks as `MEDIAPIPE_HOLISTIC` keypoints in image pixels.

    Args:
      pose: (33, 3) float pose landmarks `(x, y, visibility)`, x and y normalised by the image
        width and height (MediaPipe's normalised landmarks), visibility in 0..1.
      hands: per detected hand (at most 2), (21, 2) float normalised landmark `(x, y)`.
      labels: MediaPipe's handedness label per hand ("Left" / "Right", selfie convention).
      image_shape: the image's (H, W, ...) shape.
    Returns:
      (75, 3) float64 `(x, y, confidence)` in pixels: pose rows with confidence = visibility,
      then the left and the right hand (`assign_hands`) with confidence 1, or all zero if missing.
    """
    scale = np.array([image_shape[1], image_shape[0]], np.float64)
    pose = np.asarray(pose, np.float64)
    if pose.shape != (NUM_POSE_LANDMARKS, 3):
        raise ValueError(f"pose landmarks: expected ({NUM_POSE_LANDMARKS}, 3), got {pose.shape}")
    hand_px = []
    for points in hands:
        points = np.asarray(points, np.float64)
        if points.shape != (NUM_HAND_LANDMARKS, 2):
            raise ValueError(f"hand landmarks: expected ({NUM_HAND_LANDMARKS}, 2), got {points.shape}")
        hand_px.append(points * scale)
    keypoints = np.zeros((MEDIAPIPE_HOLISTIC.num_keypoints, 3))
    keypoints[:NUM_POSE_LANDMARKS, :2] = pose[:, :2] * scale
    keypoints[:NUM_POSE_LANDMARKS, 2] = pose[:, 2]
    pose_wrists = keypoints[list(POSE_WRISTS), :2]
    for side, hand in enumerate(assign_hands(hand_px, labels, pose_wrists)):
        if hand is not None:
            start = NUM_POSE_LANDMARKS + side * NUM_HAND_LANDMARKS
            keypoints[start:start + NUM_HAND_LANDMARKS, :2] = hand_px[hand]
            keypoints[start:start + NUM_HAND_LANDMARKS, 2] = 1.0
    return keypoints


class MediaPipeDetector:
    """MediaPipe pose + hands on BGR images; construct once per run, then call per frame.

    Args:
      static_image_mode: True treats every image on its own (unrelated images); False treats the
        calls as one video stream, tracking the person and hands between frames.
      min_detection_confidence: MediaPipe's threshold for finding the person and each hand, 0..1.
    Raises:
      FmocapError: mediapipe (the `detect` extra) cannot be imported or lacks `mp.solutions`.
    """

    def __init__(self, *, static_image_mode: bool = True, min_detection_confidence: float = 0.5):
        try:
            import mediapipe as mp
        except ImportError as exc:
            raise FmocapError(f"--detector mediapipe needs mediapipe ({exc}): install the project's "
                              "`detect` extra in an environment without opencv-python-headless "
                              "(see README)") from None
        solutions = getattr(mp, "solutions", None)
        if solutions is None:
            raise FmocapError(f"mediapipe {getattr(mp, '__version__', '?')} lacks the legacy "
                              "mp.solutions API: install the `detect` extra (mediapipe==0.10.14)")
        warnings.filterwarnings("ignore", message=_PROTOBUF_DEPRECATION, category=UserWarning)
        with _quiet_native_stderr():
            pose = solutions.pose.Pose(static_image_mode=static_image_mode, model_complexity=1,
                                       min_detection_confidence=min_detection_confidence)
            hands = solutions.hands.Hands(static_image_mode=static_image_mode, max_num_hands=2,
                                          model_complexity=1, min_detection_confidence=min_detection_confidence)
            blank = np.zeros((64, 64, 3), np.uint8)  # nobody: opens the graphs' models now, tracks nothing
            pose.process(blank)
            hands.process(blank)
        self._models = (pose, hands)

    def __call__(self, image_bgr: np.ndarray) -> list[Detection]:
        """The person in one (H, W, 3) uint8 BGR image: a list of 0 or 1 `Detection`s with
        `MEDIAPIPE_HOLISTIC` keypoints in pixels."""
        image = np.asarray(image_bgr)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {image.shape} {image.dtype}")
        if self._models is None:
            raise ValueError("the MediaPipe detector is closed")
        pose_model, hands_model = self._models
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        with _quiet_native_stderr():
            found = pose_model.process(rgb).pose_landmarks
            result = None if found is None else hands_model.process(rgb)
        if found is None:
            return []
        pose = np.array([(p.x, p.y, p.visibility) for p in found.landmark])
        hands = [np.array([(p.x, p.y) for p in h.landmark]) for h in result.multi_hand_landmarks or ()]
        labels = [c.classification[0].label for c in result.multi_handedness or ()]
        detection = detection_from_keypoints(holistic_keypoints(pose, hands, labels, image.shape),
                                             MEDIAPIPE_HOLISTIC, image.shape)
        return [] if detection is None else [detection]

    def close(self) -> None:
        """Frees MediaPipe's graphs (again: nothing); the detector cannot be called afterwards."""
        if self._models is not None:
            with _quiet_native_stderr():
                for model in self._models:
                    model.close()
            self._models = None

    def __enter__(self) -> MediaPipeDetector:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
