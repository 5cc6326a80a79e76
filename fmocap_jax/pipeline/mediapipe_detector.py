"""The MediaPipe detector (`fmocap run --detector mediapipe`, the default where it imports): every visible person's body
and hand keypoints per image, in `MEDIAPIPE_HOLISTIC` order, with MediaPipe's 3D world landmarks.

Route: MediaPipe's own calculator graphs (`mediapipe_graphs`), run person by person: mediapipe
0.10.14's legacy `mp.solutions.pose.Pose` finds at most one person (it keeps the first BlazePose
detection), and OpenCV's dnn cannot load the detector model (DENSIFY). The graphs used:

* `PoseDetectionCpu`: the BlazePose person detector, ALL its detections (after its own
  non-maximum suppression), each with its two alignment points (hip centre, top of the body's
  circle);
* `PoseLandmarkByRoiCpu`: the pose landmark model (model_complexity=1, "full") on a given rotated
  square region of the full image. MediaPipe crops and rotates that region to 256 x 256 itself and
  projects the landmarks back to full-image coordinates, so no coordinate is mapped by hand (a
  region of a crop gives the same landmarks as the same region of the image, to 1e-4 px).

Search (every image in static mode): the detector on the whole image (letterboxed by the graph to
224 x 224) and, for images at least `2 * MIN_WINDOW` long, on squares of side min(short side,
long side / 2) overlapping by half (`search_windows`: 7 windows on 1280 x 720 and 810 x 1080),
where people too small for the whole image's 224 pixels are seen twice as large. Detections, most
confident first: one whose alignment points are a found person's is skipped; otherwise the landmark
model runs on its region (`roi_from_points`, MediaPipe's rule: 2.5 radii, turned upright), then once
more on the region of those landmarks' own alignment points (as MediaPipe's tracking does; it
repairs coarse regions from the small windows), and the result is a new person unless the median
distance of its 33 landmarks to a found person's is below `SAME_PERSON` of its size (duplicates:
the more confident detection, tried first, is kept).

Figures (measured here; the old route is legacy `Pose` + `Hands` on the whole image):

| photo | old route | this route | seconds per photo, 2 cores, wall (two lanes) |
|---|---|---|---|
| zidane.jpg 1280 x 720, two men | none at 0.5 | 2 (noses x 612, 991) | 0.63 |
| bus.jpg 810 x 1080 | 1 | 3 (the two whole men in front, the man cut by the right edge) | 0.71 |
| astronaut 512 x 512 | 1 | 1 | 0.31 |
| grace_hopper 512 x 600 | 1 | 1 | 0.32 |
| coffee | 0 | 0 | 0.22 |

Per call (CPU): detector ~0.03 s a window, landmark model ~0.04 s, hand landmark model ~0.015 s a
hand (MediaPipe Hands on a person's region, palm detection included, took ~0.17 s).
People cut through the face by an edge: the BlazePose detector keys on the face (it scores bus.jpg's
man walking out on the right 0.28 in one window only), so a search (still images, or video while
nobody is followed) also runs the landmark model on regions centred on the left and right edges
(`edge_regions`); a person found there must span `EDGE_MIN_WIDTH` of the width. bus.jpg's fourth
person, a sliver at the left edge, is not found. Where two people overlap (zidane.jpg's pointing
arm) the landmark model may put one person's wrist on the other's arm.
`min_detection_confidence` defaults to 0.3 (`DEFAULT_DETECTION_CONFIDENCE`): zidane's man on the
right scores 0.38 on the whole image, 0.5-0.7 in windows.

Confidence: pose landmarks with visibility below `MIN_VISIBILITY` or farther than `IMAGE_MARGIN`
outside the image get confidence 0 (the fit never sees them); others carry their visibility. A
person with fewer than `MIN_CONFIDENT_LANDMARKS` confident pose landmarks is not returned
(counted in `people_rejected`).

Hands, per person: MediaPipe's hand landmark graph (`HandLandmarkCpu`, the model of Hands without
its palm detector) on each hand's region from the pose landmarks (`hand_roi_from_pose`: wrist,
pinky and index knuckles, as Holistic does), skipped where that pose wrist is not confident; its
presence threshold `min_hand_confidence`. Running Hands (palm detection, then landmarks) on the
whole person's region instead cost ~3x more and found no more hands on bus.jpg and zidane.jpg. The
hands found are given to this person's wrists:

* Handedness: MediaPipe's hand label assumes a mirrored (selfie) image, so for a normal camera
  image its "Left" is the person's right hand and "Right" the person's left (`unmirrored_side`).
  The label is often wrong on single frames, so it only breaks ties.
* The rule that decides is distance: of the ways to give each detected hand a different body
  side, the one with the smallest sum of pixel distances between each hand's wrist landmark and
  the pose's wrist of its side wins (ties: the one that agrees with more un-mirrored labels). It
  keeps hands and body consistent even where the pose itself swaps left and right (a person seen
  from behind). A hand whose wrist lies more than `MAX_WRIST_GAP` hand sizes from its pose wrist
  is dropped as not this person's (counted in `hands_dropped`: a neighbour's hand in the region).

Detected hand landmarks have confidence 1 (0 outside the image), missing hands 0.
`holistic_keypoints` is that mapping on plain arrays, usable without mediapipe.

World landmarks (`Detection.world_landmarks`): the pose's 33 `(x, y, z, visibility)` in metres from
the landmark graph (origin at the hips' centre), each hand's 21 `(x, y, z)` from Hands'
`multi_hand_world_landmarks`, given to the same side as its 2D landmarks.

Video (`static_image_mode=False`): each person found is followed: the landmark model runs on the
region of its previous frame's alignment points (MediaPipe's own tracking rule, per person, so
no `Pose(static_image_mode=False)` instance, which tracks one stream, is needed), and its
landmarks are filtered (`_smoothed`: an alpha-beta filter of the pixel positions, no lag at
constant speed, and an exponential average of the visibilities, so landmarks near
`MIN_VISIBILITY` do not flicker; world landmarks are not filtered). The search reruns every `redetect_every` frames, when a
followed person is lost (presence below `MIN_PRESENCE`) and while nobody is followed; it skips
the people followed. Measured on bus.jpg shifted 3 px per frame (10 frames): 2 people in every
frame, each person's median keypoint shift within 2 px of 3 px per frame, frame-to-frame body box
width changes under 9%. Per frame (the astronaut, 640 x 480, 2 cores): the pose landmark model
~38 ms a person, the hand landmark model ~15 ms a hand, the search ~0.3 s; 84 ms a frame on
average with `redetect_every` 30. Static search on every frame instead was jumpier (zidane: box widths 208-476 px
for the same man versus 435-495 followed).

Two cores: the graphs run on two lanes (`mediapipe_graphs.MediaPipeGraphs.on_two_lanes`): a person's
two hands, the landmark model of the people followed, the search's detector windows. The logic that
combines their results stays sequential, in the same order.

Inputs: (H, W, 3) BGR, (H, W, 4) BGRA or (H, W) grayscale images, uint8 or uint16
(`as_bgr_uint8`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..body.skeleton import HAND_ORDER
from ..integration.keypoints import MEDIAPIPE_HOLISTIC
from .detection import Detection, WorldLandmarks, detection_from_keypoints
from .mediapipe_graphs import MediaPipeGraphs, Roi, as_bgr_uint8, is_native_noise, quiet_native_stderr

__all__ = [
    "DEFAULT_DETECTION_CONFIDENCE",
    "IMAGE_MARGIN",
    "MAX_WRIST_GAP",
    "MIN_CONFIDENT_LANDMARKS",
    "MIN_VISIBILITY",
    "MediaPipeDetector",
    "as_bgr_uint8",
    "assign_hands",
    "holistic_keypoints",
    "is_native_noise",
    "pose_confidences",
    "roi_from_points",
    "search_windows",
    "unmirrored_side",
]

NUM_POSE_LANDMARKS = 33
NUM_HAND_LANDMARKS = 21
POSE_WRISTS = (15, 16)
"""Pose landmark indices of the left and right wrist."""
MAX_WRIST_GAP = 1.5
"""Largest distance between a hand's wrist landmark and its pose wrist, in hand sizes (the larger
side of the bounding box of the hand's landmarks); farther hands are dropped."""
DEFAULT_DETECTION_CONFIDENCE = 0.3
"""Default score a BlazePose person detection needs (module docstring: zidane's man on the right
scores 0.38 on the whole image)."""
NEW_PERSON_CONFIDENCE = 0.5
"""Video mode: the score a detection needs to add a person while others are followed (MediaPipe's
own default threshold; the detector's lower one applies while nobody is followed). At 0.3, zidane.jpg
scaled to 640 x 360 gained two phantoms in a re-search (scores 0.30 and 0.34: a face in the crowd
with a "body" drawn across both men, and one between them) that were then followed for good."""
MIN_VISIBILITY = 0.5
"""Pose landmarks less visible than this get confidence 0 in the keypoints."""
IMAGE_MARGIN = 0.02
"""Pose and hand landmarks farther outside the image than this fraction of its width / height
get confidence 0."""
MIN_CONFIDENT_LANDMARKS = 6
"""Confident pose landmarks a person needs to be returned (fewer: counted in `people_rejected`)."""
MIN_PRESENCE = 0.5
"""The pose landmark model's presence score a person (found or tracked) needs (MediaPipe's default
`min_tracking_confidence`)."""
MIN_WINDOW = 320
"""The search's windows are at least this many pixels across (smaller images: the whole image only)."""
TORSO_MARGIN = 0.25
"""The torso reaches this many shoulder widths beyond each shoulder's side (the arms)."""
PHANTOM_SIZE = 1.0 / 3.0
"""A person this much smaller than one found already, with its face inside that one's landmarks'
extent, is taken for a phantom of the larger body."""
TORSO_DEPTH = 1.5
"""Where a hip is unseen, the torso reaches this many shoulder widths below the shoulder."""
SAME_FACE = 0.12
"""Two results are one person when their face landmarks' median distance is below this share of
the size (see `_same_person`)."""
SAME_PERSON = 0.25
"""Two pose results are one person when the median distance of their 33 landmarks is below this
fraction of the smaller one's size (hip centre to the top of its body circle)."""
SMOOTH_POSITION = 0.6
SMOOTH_VELOCITY = 0.2
SMOOTH_VISIBILITY = 0.4
"""Video mode's filter of followed people's landmarks (`_smoothed`): the weights of the new
measurement in the position, the velocity and the visibility."""
POSE_HAND_POINTS = ((15, 17, 19), (16, 18, 20))
"""Pose landmarks of the left and right hand: wrist, pinky knuckle, index knuckle."""
HAND_ROI_SCALE = 4.0
HAND_ROI_SHIFT = 0.9
"""The hand region from the pose: side and centre (`hand_roi_from_pose`), measured on bus.jpg and
zidane.jpg (the hand landmark model finds the hands it found on Hands' whole-person regions)."""
"""A person's hand search region: the square on its pose landmarks' box, this much larger."""
_FILL = 0  # the padding of square crops: black, as MediaPipe's own letterboxing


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
    label_sides = [HAND_ORDER.index(unmirrored_side(label)) for label in labels]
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




def roi_from_points(centre, top, scale: float = 1.25) -> Roi:
    """MediaPipe's pose region from its two alignment points, pixels (`PoseDetectionToRoi` and
    `PoseLandmarksToRoi`): the hip centre and the top of the body's circle. The square is centred
    on the hips, `2 * scale` radii across, turned so that the top point is up."""
    (x0, y0), (x1, y1) = np.asarray(centre, np.float64), np.asarray(top, np.float64)
    rotation = math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0)
    rotation = (rotation + math.pi) % (2 * math.pi) - math.pi
    return Roi(float(x0), float(y0), float(2 * scale * math.hypot(x1 - x0, y1 - y0)), rotation)


def search_windows(height: int, width: int) -> list[tuple[int, int, int, int]]:
    """The image windows `(x0, y0, x1, y1)` the person search runs the detector on: the whole image,
    then (images at least `2 * MIN_WINDOW` long) squares of side min(short side, long side / 2)
    overlapping by half, so that people too small for the whole image's 224-pixel detector input
    are seen twice as large."""
    windows = [(0, 0, int(width), int(height))]
    side = min(min(height, width), max(height, width) // 2)
    if max(height, width) < 2 * MIN_WINDOW:
        return windows

    def starts(length: int) -> list[int]:
        count = max(1, math.ceil((length - side) / (side / 2)) + 1)
        return sorted({int(round(v)) for v in np.linspace(0, length - side, count)})

    windows += [(x, y, x + side, y + side) for y in starts(height) for x in starts(width)]
    return windows


EDGE_REGIONS = ((0.45, 0.6), (0.6, 0.45), (0.45, 0.45), (0.6, 0.6))
"""`edge_regions`: (centre height, side) as shares of the image height, for the regions centred on
the left and right edges."""
EDGE_MIN_WIDTH = 0.125
"""A person found in an edge region needs its confident landmarks to span at least this share of
the image width (grace_hopper.jpg's dark left margin gave a 25-pixel "person"; bus.jpg's man cut by
the right edge spans 128 of 810)."""


def edge_regions(height: int, width: int) -> list[Roi]:
    """Landmark-model regions centred on the left and right image edges (`EDGE_REGIONS`), for people
    the edge cuts through the face: BlazePose's detector finds people by their faces, so it never
    proposes them, but the landmark model finds them from a region around their body (bus.jpg's
    man walking out on the right, from a region centred at 1.0 W, 0.6 H, of side 0.45 H)."""
    return [Roi(x, fy * height, fs * height, 0.0) for x in (0.0, float(width)) for fy, fs in EDGE_REGIONS]


def pose_confidences(pose_px: np.ndarray, image_shape) -> np.ndarray:
    """(33,) confidence of pose landmarks `(x, y, ..., visibility)` (N, >= 3, pixels, visibility
    last): the visibility, or 0 below `MIN_VISIBILITY` or farther than `IMAGE_MARGIN` outside the
    image."""
    pose_px = np.asarray(pose_px, np.float64)
    visibility = pose_px[:, -1]
    return np.where((visibility >= MIN_VISIBILITY) & _inside(pose_px[:, :2], image_shape), visibility, 0.0)


def _inside(points: np.ndarray, image_shape) -> np.ndarray:
    height, width = float(image_shape[0]), float(image_shape[1])
    mx, my = IMAGE_MARGIN * width, IMAGE_MARGIN * height
    x, y = points[:, 0], points[:, 1]
    return np.isfinite(points).all(axis=1) & (x >= -mx) & (x <= width + mx) & (y >= -my) & (y <= height + my)


@dataclasses.dataclass
class _Person:
    """One pose landmark model result, full-image pixels."""

    score: float  # the detection's score (tracked people keep theirs)
    pose: np.ndarray  # (33, 4) x, y (pixels), z (MediaPipe's relative depth, pixels), visibility
    world: np.ndarray  # (33, 4) metres + visibility
    aux: np.ndarray  # (2, 2) the alignment points (hip centre, top of the body circle), pixels
    velocity: np.ndarray | None = None  # video mode: (35, 2) pixels per frame of pose and aux points
    follows: int | None = None  # video mode: the id of the person followed (`Detection.follows`)

    @property
    def radius(self) -> float:
        return float(np.linalg.norm(self.aux[1] - self.aux[0]))

    def roi(self) -> Roi:
        return roi_from_points(self.aux[0], self.aux[1])


def _smoothed(new: _Person, previous: _Person) -> _Person:
    """Video mode: the new landmarks of a followed person filtered with its previous ones. Pixel
    positions (pose and alignment points): an alpha-beta filter (`SMOOTH_POSITION`,
    `SMOOTH_VELOCITY`; no lag at constant speed); visibilities: an exponential average
    (`SMOOTH_VISIBILITY`, so that landmarks near `MIN_VISIBILITY` do not flicker)."""
    points = np.vstack([previous.pose[:, :2], previous.aux])
    velocity = np.zeros_like(points) if previous.velocity is None else previous.velocity
    predicted = points + velocity
    residual = np.vstack([new.pose[:, :2], new.aux]) - predicted
    points = predicted + SMOOTH_POSITION * residual
    pose = new.pose.copy()
    pose[:, :2] = points[:NUM_POSE_LANDMARKS]
    pose[:, 3] = previous.pose[:, 3] + SMOOTH_VISIBILITY * (new.pose[:, 3] - previous.pose[:, 3])
    return _Person(new.score, pose, new.world, points[NUM_POSE_LANDMARKS:],
                   velocity + SMOOTH_VELOCITY * residual, previous.follows)


def _same_person(a: _Person, b: _Person) -> bool:
    """One person twice: the 33 landmarks' median distance under `SAME_PERSON` of the size, or the
    face's 11 (nose, eyes, ears, mouth) under `SAME_FACE` (two readings of one body that differ
    in the limbs; two people's faces are never that close)."""
    size = max(min(a.radius, b.radius), 1.0)
    gaps = np.linalg.norm(a.pose[:, :2] - b.pose[:, :2], axis=1)
    return bool(np.median(gaps) < SAME_PERSON * size or np.median(gaps[:11]) < SAME_FACE * size)


def _torso(person: _Person) -> np.ndarray | None:
    """(4, 2) pixels: the person's torso quadrilateral (shoulders, then hips, each at least
    `TORSO_DEPTH` shoulder widths below its shoulder; where a hip is unseen, that point), or None
    without both shoulders."""
    pose = person.pose
    shoulders = pose[[11, 12]]
    if (shoulders[:, 3] < MIN_VISIBILITY).any():
        return None
    width = float(np.linalg.norm(shoulders[0, :2] - shoulders[1, :2]))
    below = shoulders[:, :2] + np.array([0.0, TORSO_DEPTH * width])
    hips = np.where((pose[[23, 24], 3] >= MIN_VISIBILITY)[:, None], pose[[23, 24], :2], below)
    hips[:, 1] = np.maximum(hips[:, 1], below[:, 1])  # at least that deep (the hips of a bent person)
    quad = np.array([shoulders[0, :2], shoulders[1, :2], hips[1], hips[0]])
    centre = quad.mean(axis=0)
    across = (shoulders[0, :2] - shoulders[1, :2]) / max(width, 1e-6)  # widened by TORSO_MARGIN a side
    side = np.sign((quad - centre) @ across)[:, None]
    return quad + TORSO_MARGIN * width * side * across


def _phantom(person: _Person, found: Sequence[_Person]) -> bool:
    """Whether the person's nose lies on the torso of a person found already, or it is a much
    smaller person inside that one's extent: a phantom the landmark model makes of a body's chest
    (a suit's badge read as a face, upside-down people at its belt: measured on the astronaut
    scaled to 640 x 480), or a person upside down (its nose below its hips). A real person's face is
    not seen through someone else's chest."""
    nose = person.pose[0, :2].astype(np.float32)
    if nose[1] > person.pose[[23, 24], 1].mean():
        return True  # head below the hips: upside down, a reading of another body's legs or belt
    for other in found:
        torso = _torso(other)
        if torso is not None and cv2_point_in_polygon(torso, nose):
            return True
        (x0, y0), (x1, y1) = other.pose[:, :2].min(axis=0), other.pose[:, :2].max(axis=0)
        if person.radius < PHANTOM_SIZE * other.radius and x0 <= nose[0] <= x1 and y0 <= nose[1] <= y1:
            return True  # a small person inside a large one's extent
    return False


def cv2_point_in_polygon(polygon: np.ndarray, point: np.ndarray) -> bool:
    """Whether `point` (2,) lies inside the (N, 2) polygon (pixels)."""
    import cv2

    return cv2.pointPolygonTest(polygon.astype(np.float32).reshape(-1, 1, 2), (float(point[0]), float(point[1])),
                                False) > 0


def _explained(top: np.ndarray, found: Sequence[_Person]) -> bool:
    """Whether a detection's alignment points (hip centre, top) are those of a person found already."""
    return any(np.linalg.norm(top - p.aux, axis=1).max() < SAME_PERSON * max(p.radius, 1.0) for p in found)


def _square_crop(rgb: np.ndarray, x0: int, y0: int, side: int) -> np.ndarray:
    """The (side, side, 3) square of `rgb` at top-left (x0, y0), parts outside the image black."""
    height, width = rgb.shape[:2]
    canvas = np.full((side, side, 3), _FILL, np.uint8)
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x0 + side, width), min(y0 + side, height)
    if ix1 > ix0 and iy1 > iy0:
        canvas[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = rgb[iy0:iy1, ix0:ix1]
    return canvas


def hand_roi_from_pose(pose_px: np.ndarray, side: int) -> Roi | None:
    """The region of one hand from the pose landmarks (MediaPipe Holistic's idea, without its recrop
    model): centred `HAND_ROI_SHIFT` of the way from the wrist to its pinky/index knuckles' centre,
    `HAND_ROI_SCALE` times the longer of that distance and the knuckles' spread, turned so that the
    wrist-to-knuckles direction is up. `side`: 0 the person's left hand, 1 the right. None where a
    point is not finite or the hand has no extent."""
    wrist, pinky, index = (pose_px[i, :2] for i in POSE_HAND_POINTS[side])
    if not np.isfinite([wrist, pinky, index]).all():
        return None
    knuckles = 0.5 * (pinky + index)
    direction = knuckles - wrist
    size = HAND_ROI_SCALE * max(float(np.linalg.norm(direction)), float(np.linalg.norm(pinky - index)))
    if not size > 1.0:
        return None
    centre = wrist + HAND_ROI_SHIFT * direction
    return Roi(float(centre[0]), float(centre[1]), size, math.atan2(direction[0], -direction[1]))


class MediaPipeDetector:
    """Everyone's MediaPipe pose + hands in BGR images; construct once per run, then call per frame.

    Args:
      static_image_mode: True treats every image on its own (the full search each call); False
        treats the calls as one video stream and follows the people found (module docstring).
      min_detection_confidence: the score, 0..1, a BlazePose person detection needs
        (`DEFAULT_DETECTION_CONFIDENCE`).
      max_people: at most this many people per image (the most confident detections), or None.
      redetect_every: in video mode, the full search reruns every this many frames (and whenever a
        followed person is lost, or nobody is followed); 30 (a person who walks into a 30 fps
        video is found within a second): at 15 the search cost 93-100 ms a frame against 84 at 30
        (one person, 640 x 480, the search ~0.3 s).
      min_hand_confidence: the hand landmark model's presence threshold, 0..1.
    Attributes:
      hands_dropped: hands found in people's regions but given to nobody (`assign_hands`), so far.
      people_rejected: people found with fewer than `MIN_CONFIDENT_LANDMARKS` confident pose
        landmarks, not returned, so far.
    Raises:
      FmocapError: mediapipe (the `detect` extra) cannot be imported or lacks `mp.solutions`.
    """

    def __init__(self, *, static_image_mode: bool = True,
                 min_detection_confidence: float = DEFAULT_DETECTION_CONFIDENCE,
                 max_people: int | None = None, redetect_every: int = 30, min_hand_confidence: float = 0.5):
        if max_people is not None and max_people < 1:
            raise ValueError(f"max_people must be at least 1 or None, got {max_people}")
        if redetect_every < 1:
            raise ValueError(f"redetect_every must be at least 1, got {redetect_every}")
        self._graphs = MediaPipeGraphs({"pose_detector": min_detection_confidence, "pose_landmarks": MIN_PRESENCE,
                                        "hand_landmarks": min_hand_confidence})
        self.static_image_mode = bool(static_image_mode)
        self.max_people = max_people
        self.redetect_every = int(redetect_every)
        self.hands_dropped = 0
        self.people_rejected = 0
        self._tracks: list[_Person] = []
        self._track_shape: tuple[int, ...] | None = None
        self._since_search = 0
        self._followed = 0  # video mode: people followed so far (the next `follows` id)

    # --- the stages -----------------------------------------------------------------------------

    def _detections(self, rgb: np.ndarray, window, lane: int = 0) -> list[tuple[float, np.ndarray]]:
        """BlazePose detections in one window: (score, (2, 2) hip centre and body-circle top, pixels)."""
        x0, y0, x1, y1 = window
        crop = rgb if (x0, y0, x1, y1) == (0, 0, rgb.shape[1], rgb.shape[0]) else \
            np.ascontiguousarray(rgb[y0:y1, x0:x1])
        found = []
        for detection in self._graphs.process("pose_detector", crop, lane=lane).detections or ():
            points = detection.location_data.relative_keypoints
            top = np.array([(x0 + points[i].x * (x1 - x0), y0 + points[i].y * (y1 - y0)) for i in (0, 1)])
            found.append((float(detection.score[0]), top))
        return found

    def _landmarks(self, rgb: np.ndarray, roi: Roi, score: float, lane: int = 0) -> _Person | None:
        """The pose landmark model on one region of the full image (MediaPipe crops and rotates it to
        256 x 256 and projects the landmarks back to the image), or None (nobody there)."""
        if not roi.size > 1.0:
            return None
        result = self._graphs.process("pose_landmarks", rgb, roi, lane)
        if result.landmarks is None or result.world_landmarks is None or result.auxiliary_landmarks is None:
            return None
        height, width = rgb.shape[:2]
        pose = np.array([(p.x * width, p.y * height, p.z * width, p.visibility) for p in result.landmarks.landmark])
        world = np.array([(p.x, p.y, p.z, p.visibility) for p in result.world_landmarks.landmark])
        aux = np.array([(p.x * width, p.y * height) for p in result.auxiliary_landmarks.landmark][:2])
        if pose.shape != (NUM_POSE_LANDMARKS, 4) or not np.isfinite(pose[:, :2]).all():
            return None
        return _Person(score, pose, world, aux)

    def _search(self, rgb: np.ndarray, found: Sequence[_Person] = (), min_score: float = 0.0) -> list[_Person]:
        """Everyone in the image besides `found`: the detector on every `search_windows` window, the
        detections scoring at least `min_score` tried most confident first, each not explained by a
        person found already run through the landmark model twice (from the detection's region,
        then from its landmarks'); then, with no `min_score`, the `edge_regions` (score 0)."""
        found = list(found)
        known = len(found)
        candidates = [d for found_in in self._graphs.on_two_lanes(lambda window, lane: self._detections(rgb, window, lane),
                                                            search_windows(*rgb.shape[:2])) for d in found_in]
        for score, top in sorted(candidates, key=lambda d: -d[0]):
            if score < min_score or _explained(top, found):
                continue
            self._add_person(rgb, self._landmarks(rgb, roi_from_points(top[0], top[1]), score), found)
        if min_score <= 0.0:  # people cut through the face by the edge (no detection score to pass a bar)
            height, width = rgb.shape[:2]
            at_edges = self._graphs.on_two_lanes(lambda roi, lane: self._landmarks(rgb, roi, 0.0, lane),
                                          edge_regions(height, width))
            for person in at_edges:
                if person is not None:
                    seen = person.pose[pose_confidences(person.pose, rgb.shape) > 0, 0]
                    if seen.size and np.ptp(seen) >= EDGE_MIN_WIDTH * width:
                        self._add_person(rgb, person, found)
        return found[known:]

    def _add_person(self, rgb: np.ndarray, person: _Person | None, found: list[_Person]) -> None:
        """Append `person` (a first landmark result) to `found` unless it is one of them; it is run
        again from its own landmarks' region first, and must then not be a `_phantom`."""
        if person is None or any(_same_person(person, p) for p in found):
            return
        person = self._landmarks(rgb, person.roi(), person.score) or person
        if not any(_same_person(person, p) for p in found) and not _phantom(person, found):
            found.append(person)

    def _follow(self, rgb: np.ndarray) -> list[_Person]:
        """Video mode: each followed person's landmarks from the region of its previous ones; the
        search for the others every `redetect_every` frames, when someone is lost, or nobody followed
        (while someone is followed, a new person needs `NEW_PERSON_CONFIDENCE`)."""
        if self._track_shape != rgb.shape:
            self._tracks = []
        people, lost = [], False
        followed = self._graphs.on_two_lanes(lambda previous, lane: self._landmarks(rgb, previous.roi(), previous.score, lane),
                                      self._tracks)
        for previous, person in zip(self._tracks, followed):
            if person is None or any(_same_person(person, p) for p in people) or _phantom(person, people):
                lost = lost or person is None
                continue
            person = _smoothed(person, previous)
            people.append(person)
        self._since_search += 1
        if lost or not people or self._since_search >= self.redetect_every:
            for person in self._search(rgb, people, NEW_PERSON_CONFIDENCE if people else 0.0):
                person.follows, self._followed = self._followed, self._followed + 1
                people.append(person)
            self._since_search = 0
        return people

    def _hands(self, rgb: np.ndarray, person: _Person, confidence: np.ndarray):
        """The hand landmark model on each hand's region from the pose (`hand_roi_from_pose`; a hand
        whose pose wrist is not confident is skipped): (21, 2) pixel landmarks, (21, 3) world
        landmarks and the handedness label per hand found."""
        height, width = rgb.shape[:2]
        rois = [hand_roi_from_pose(person.pose, side) for side in (0, 1) if confidence[POSE_WRISTS[side]]]

        def hand(roi: Roi, lane: int):
            result = self._graphs.process("hand_landmarks", rgb, roi, lane)
            if result.landmarks is None or result.world_landmarks is None or result.handedness is None:
                return None
            pixels = np.array([(p.x * width, p.y * height) for p in result.landmarks.landmark])
            metres = np.array([(p.x, p.y, p.z) for p in result.world_landmarks.landmark])
            return pixels, metres, result.handedness.classification[0].label

        return [h for h in self._graphs.on_two_lanes(hand, [roi for roi in rois if roi is not None]) if h is not None]

    def _detection(self, rgb: np.ndarray, person: _Person) -> Detection | None:
        """The person as a `Detection`, or None (too few confident landmarks: counted as rejected)."""
        shape = rgb.shape
        confidence = pose_confidences(person.pose, shape)
        if np.count_nonzero(confidence) < MIN_CONFIDENT_LANDMARKS:
            self.people_rejected += 1
            return None
        hands = self._hands(rgb, person, confidence)
        sides = assign_hands([h[0] for h in hands], [h[2] for h in hands], person.pose[list(POSE_WRISTS), :2])
        self.hands_dropped += len(hands) - sum(s is not None for s in sides)
        scale = np.array([shape[1], shape[0]], np.float64)
        kept = [hands[s] for s in sides if s is not None]
        keypoints = holistic_keypoints(np.column_stack([person.pose[:, :2] / scale, confidence]),
                                       [h[0] / scale for h in kept], [h[2] for h in kept], shape)
        for side in range(2):  # hand landmarks outside the image: missing
            rows = slice(NUM_POSE_LANDMARKS + side * NUM_HAND_LANDMARKS,
                         NUM_POSE_LANDMARKS + (side + 1) * NUM_HAND_LANDMARKS)
            keypoints[rows, 2] *= _inside(keypoints[rows, :2], shape)
        detection = detection_from_keypoints(keypoints, MEDIAPIPE_HOLISTIC, shape)
        if detection is None:
            self.people_rejected += 1
            return None
        world_hands = [None if s is None else np.asarray(hands[s][1], np.float64) for s in sides]
        return dataclasses.replace(detection, follows=person.follows, world_landmarks=WorldLandmarks(
            pose=np.asarray(person.world, np.float64), left_hand=world_hands[0], right_hand=world_hands[1]))

    # --- the interface --------------------------------------------------------------------------

    def __call__(self, image_bgr: np.ndarray) -> list[Detection]:
        """Everyone in one image ((H, W, 3) BGR, (H, W, 4) BGRA or (H, W) grayscale; uint8 or uint16):
        a `Detection` per person, most confident first, with `MEDIAPIPE_HOLISTIC` keypoints in
        pixels and `world_landmarks`."""
        image = as_bgr_uint8(image_bgr)
        if self._graphs is None:
            raise ValueError("the MediaPipe detector is closed")
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        with quiet_native_stderr():
            if self.static_image_mode:
                people = self._search(rgb)
            else:
                people = self._follow(rgb)
            people.sort(key=lambda p: -p.score)
            detections, kept = [], []
            for person in people:
                if self.max_people is not None and len(detections) >= self.max_people:
                    break
                detection = self._detection(rgb, person)
                if detection is not None:
                    detections.append(detection)
                    kept.append(person)
        if not self.static_image_mode:
            self._tracks, self._track_shape = kept, rgb.shape
        return detections

    def close(self) -> None:
        """Frees MediaPipe's graphs (again: nothing); the detector cannot be called afterwards."""
        if self._graphs is not None:
            self._graphs.close()
            self._graphs = None
            self._tracks = []

    def __enter__(self) -> MediaPipeDetector:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
