"""The MediaPipe detector (`fmocap run --detector mediapipe`, the default where it imports): every visible person's body
and hand keypoints per image, in `MEDIAPIPE_HOLISTIC` order, with MediaPipe's 3D world landmarks.

Route: MediaPipe's own calculator graphs (`mediapipe_graphs`), run person by person: mediapipe
0.10.14's legacy `mp.solutions.pose.Pose` finds at most one person (it keeps the first BlazePose
detection), and OpenCV's dnn cannot load the detector model (DENSIFY). The graphs used:

* `PoseDetectionCpu`: the BlazePose person detector, ALL its detections (after its own
  non-maximum suppression), each with its two alignment points (hip centre, top of the body's
  circle);
* `FaceDetectionFullRangeCpu`: BlazeFace full range, face boxes with 6 keypoints;
* `PoseLandmarkByRoiCpu`: the pose landmark model (model_complexity=1, "full") on a given rotated
  square region of the full image, with its presence score and its person mask (segmentation)
  projected on the whole image. MediaPipe crops and rotates that region to 256 x 256 itself and
  projects the landmarks back to full-image coordinates, so no coordinate is mapped by hand (a
  region of a crop gives the same landmarks as the same region of the image, to 1e-4 px).

Search (every image in static mode; `person_search` holds its array functions). Windows: the whole
image (letterboxed by the graphs) and, for images at least `2 * MIN_WINDOW` long, squares of side
min(short side, long side / 2) overlapping by half (`search_windows`: 7 windows on 1280 x 720 and
810 x 1080), where people too small for the whole image are seen twice as large. Proposals, each a
region for the landmark model, in this order:

1. the pose detector's detections in every window, most confident first (`roi_from_points`,
   MediaPipe's rule: 2.5 radii, turned upright); one whose alignment points are a found person's
   is not run (counted a duplicate);
2. the face detector's faces in every window (`merge_faces`; score `FACE_MIN_SCORE`) that no
   person found so far explains (`match_faces`: its pose face points in the box, one to one),
   each with the body region its face implies (`body_roi_from_face`: the face-to-alignment-points
   geometry measured on the people found, `FACE_BODIES` in turn); kept only where a reading's face
   points lie in that face box (a face proposal that reads someone else is a face disagreement);
3. the `edge_regions` (with no score bar: video re-searches skip them while people are followed),
   for people cut through the face by an edge, whom the face-keyed detectors never propose
   (bus.jpg's man walking out on the right).

Each is confirmed by the landmark model: its presence must reach `MIN_PRESENCE` (else: no
landmarks); it runs once more from its reading's own alignment points (as MediaPipe's tracking
does). A reading of the same person as one found (`_same_person`: the median distance of the 33
landmarks, or of the face's, is small against its size; or both readings' face points in one face
box) is a duplicate; of the two the reading a face box agrees with is kept, else the first. Then a
new person is rejected where its face disagrees with the face detector (`_face_disagrees`: no face
box holds its face points, and some of them lie in another person's face box, or its nose lies on
the mask of another person whose face a box holds, the landmark model reading a second body off
someone's chest, belt or face; or it came from an edge region with its whole face in the frame), or
where an edge region's person is narrower than `EDGE_MIN_WIDTH` of the image (grace_hopper's flag).
`counts` keeps the proposals per source, the confirmed people and the rejections per reason;
`Detection.found_by["person"]` says which source found each person (`followed` in video).

Seen landmarks: a pose landmark is seen where its visibility is at least `MIN_VISIBILITY`, it lies
at most `IMAGE_MARGIN` outside the image, and the person's own mask reaches it (`seen_landmarks`:
the mask's largest value within `MASK_SAMPLE` body radii at least `MASK_THRESHOLD`). Unseen
landmarks get confidence 0 (x and y kept: the fit never sees them); seen ones carry their
visibility. A person with fewer than `MIN_CONFIDENT_LANDMARKS` seen pose landmarks is not returned
(counted in `people_rejected`). Who is in front of whom is not used: MediaPipe's z is relative to
each person's own hips (not comparable between people), and where two people overlap their masks
often both cover the overlap (t1.jpg's tall man's mask covers Phoebe in front of him). Measured
on t1.jpg (1280 x 886, six people round a card table): visibility is 0.99-1.0 for the hips the
table hides and 0.28-0.82 for the knees; the masks leave out the table, so landmarks off the person
(Ross's and Monica's knees) come out unseen, but MediaPipe puts seated people's
hidden hips and knees on their own visible arms and torso (Chandler's knees on his forearms, at
visibility 0.67 and 0.79), which the mask cannot tell from seen ones; the tall man's mask (from
the region his face implies) leaves out his left shoulder.

Figures (measured here; the old route is legacy `Pose` + `Hands` on the whole image; seconds:
MediaPipe only, the faster of two calls after a first, 2 cores shared with other work, wall, two
lanes, before / after the face proposals and masks, measured in one run):

| photo | old route | this route | seconds per photo |
|---|---|---|---|
| zidane.jpg 1280 x 720, two men | none at 0.5 | 2 (noses x 612, 991) | 0.89 / 0.92 |
| bus.jpg 810 x 1080 | 1 | 3 (the two whole men in front, the man cut by the right edge) | 0.95 / 1.15 |
| astronaut 512 x 512 | 1 | 1 | 0.43 / 0.56 |
| grace_hopper 512 x 600 | 1 | 1 | 0.51 / 0.43 |
| t1.jpg 1280 x 886, six people | - | 6 (5 before the face proposals: the tall man standing behind missed) | 1.68 / 2.16 |

Per call (CPU): detector ~0.03 s a window, landmark model ~0.04 s, hand landmark model ~0.015 s a
hand (MediaPipe Hands on a person's region, palm detection included, took ~0.17 s).
bus.jpg's fourth person, a sliver at the left edge, is not found. Where two people overlap
(zidane.jpg's pointing arm) the landmark model may put one person's wrist on the other's arm.
`min_detection_confidence` defaults to 0.3 (`DEFAULT_DETECTION_CONFIDENCE`): zidane's man on the
right scores 0.38 on the whole image, 0.5-0.7 in windows.

Hands, everyone's at once (`hand_search.HandSearch`): proposals from each kept person's pose wrists
and from palm detections on the whole image and in each person's region, each confirmed by the hand
landmark model, duplicates merged, then given one to one to the arms they continue (over all people,
handedness only breaking ties); a hand no arm explains is nobody's (`hands_dropped`). A hand's
landmarks have confidence 1 (0 farther than `IMAGE_MARGIN` outside the image), missing hands 0;
`holistic_keypoints` is that mapping on plain arrays, usable without mediapipe. `found_by` says
where the person and each hand came from. On the card-table photo (six people, seven hands clearly
visible): all six people and five hands given (the pose-wrist route alone gave four, one of them
to the wrong man).

World landmarks (`Detection.world_landmarks`): the pose's 33 `(x, y, z, visibility)` in metres from
the landmark graph (origin at the hips' centre), each hand's 21 `(x, y, z)` from the hand landmark
model's world landmarks, given to the same side as its 2D landmarks.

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

import collections
import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..body.skeleton import HAND_ORDER
from ..integration.keypoints import MEDIAPIPE_HOLISTIC
from .detection import Detection, WorldLandmarks, detection_from_keypoints
from . import hand_search
from .mediapipe_graphs import (NUM_HAND_LANDMARKS, NUM_POSE_LANDMARKS, MediaPipeGraphs, Roi, as_bgr_uint8, is_native_noise,
                               quiet_native_stderr)
from .person_search import (FACE_BODIES, FACE_MIN_SCORE, FACE_POINTS, FACE_TO_RADIUS, MASK_SAMPLE, MASK_THRESHOLD,
                            FaceBox, body_roi_from_face, face_agrees, in_box, mask_support, match_faces, merge_faces)

__all__ = [
    "DEFAULT_DETECTION_CONFIDENCE",
    "HAND_COUNTS",
    "IMAGE_MARGIN",
    "MIN_CONFIDENT_LANDMARKS",
    "MIN_VISIBILITY",
    "MediaPipeDetector",
    "as_bgr_uint8",
    "holistic_keypoints",
    "is_native_noise",
    "pose_confidences",
    "roi_from_points",
    "search_windows",
    "seen_landmarks",
]

POSE_WRISTS = (15, 16)
"""Pose landmark indices of the left and right wrist."""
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
"""Seen pose landmarks (`seen_landmarks`) a person needs to be returned (fewer: counted in `people_rejected`)."""
PERSON_SOURCES = ("pose_detector", "face_detector", "edge_region", "followed")
"""Where a person is proposed (`Detection.found_by["person"]`)."""
MIN_PRESENCE = 0.5
"""The pose landmark model's presence score a person (found or tracked) needs (MediaPipe's default
`min_tracking_confidence`)."""
MIN_WINDOW = 320
"""The search's windows are at least this many pixels across (smaller images: the whole image only)."""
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
"""A person found in an edge region needs its seen landmarks to span at least this share of the
image width (grace_hopper.jpg's flag at the left edge gave a 25-pixel "person" with its face cut by
the edge; bus.jpg's man cut by the right edge spans 128 of 810)."""


def edge_regions(height: int, width: int) -> list[Roi]:
    """Landmark-model regions centred on the left and right image edges (`EDGE_REGIONS`), for people
    the edge cuts through the face: BlazePose's detector finds people by their faces, so it never
    proposes them, but the landmark model finds them from a region around their body (bus.jpg's
    man walking out on the right, from a region centred at 1.0 W, 0.6 H, of side 0.45 H)."""
    return [Roi(x, fy * height, fs * height, 0.0) for x in (0.0, float(width)) for fy, fs in EDGE_REGIONS]


def holistic_keypoints(pose: np.ndarray, left_hand: np.ndarray | None, right_hand: np.ndarray | None,
                       image_shape) -> np.ndarray:
    """One person's MediaPipe landmarks as `MEDIAPIPE_HOLISTIC` keypoints in image pixels.

    Args:
      pose: (33, 3) float pose landmarks `(x, y, confidence)` in pixels (confidence 0: unseen).
      left_hand, right_hand: the person's hands' (21, 2) float landmark `(x, y)` in pixels, or None
        (not found; `hand_search` decides whose hand is whose).
      image_shape: the image's (H, W, ...) shape.
    Returns:
      (75, 3) float64 `(x, y, confidence)`: the pose rows, then the left and the right hand with
      confidence 1 (0 farther than `IMAGE_MARGIN` outside the image), or all zero where missing.
    """
    pose = np.asarray(pose, np.float64)
    if pose.shape != (NUM_POSE_LANDMARKS, 3):
        raise ValueError(f"pose landmarks: expected ({NUM_POSE_LANDMARKS}, 3), got {pose.shape}")
    keypoints = np.zeros((MEDIAPIPE_HOLISTIC.num_keypoints, 3))
    keypoints[:NUM_POSE_LANDMARKS] = pose
    for side, hand in enumerate((left_hand, right_hand)):
        if hand is None:
            continue
        hand = np.asarray(hand, np.float64)
        if hand.shape != (NUM_HAND_LANDMARKS, 2):
            raise ValueError(f"hand landmarks: expected ({NUM_HAND_LANDMARKS}, 2), got {hand.shape}")
        rows = slice(NUM_POSE_LANDMARKS + side * NUM_HAND_LANDMARKS, NUM_POSE_LANDMARKS + (side + 1) * NUM_HAND_LANDMARKS)
        keypoints[rows, :2] = hand
        keypoints[rows, 2] = _inside(hand, image_shape)
    return keypoints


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
    mask: np.ndarray | None = None  # (H, W) float32 person probability (the landmark model's segmentation)
    source: str = "pose_detector"  # what proposed the person (`Detection.found_by["person"]`)
    narrow: bool = False  # an edge region's person narrower than `EDGE_MIN_WIDTH` (rejected)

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
                   velocity + SMOOTH_VELOCITY * residual, previous.follows, new.mask, "followed")


def _same_person(a: _Person, b: _Person) -> bool:
    """One person twice: the 33 landmarks' median distance under `SAME_PERSON` of the size, or the
    face's 11 (nose, eyes, ears, mouth) under `SAME_FACE` (two readings of one body that differ
    in the limbs; two people's faces are never that close)."""
    size = max(min(a.radius, b.radius), 1.0)
    gaps = np.linalg.norm(a.pose[:, :2] - b.pose[:, :2], axis=1)
    return bool(np.median(gaps) < SAME_PERSON * size or np.median(gaps[:11]) < SAME_FACE * size)


def _has_face(person: _Person, faces: Sequence[FaceBox]) -> bool:
    """Whether a face box holds all the person's pose face points."""
    return any(face_agrees(person.pose[FACE_POINTS], face.box) for face in faces)


def _same_face_box(a: _Person, b: _Person, faces: Sequence[FaceBox]) -> bool:
    """Whether one face box holds both readings' face points."""
    return any(face_agrees(a.pose[FACE_POINTS], f.box) and face_agrees(b.pose[FACE_POINTS], f.box) for f in faces)


def _face_disagrees(person: _Person, found: Sequence[_Person], faces: Sequence[FaceBox], image_shape) -> bool:
    """Whether the person's face disagrees with the face detector: no face box holds its face points
    (`FACE_POINTS`), and either some of them lie in the face box of another person (part of its
    face is someone else's), or its nose lies on the mask of another person whose face a face box
    holds (the landmark model's reading of that person's chest, belt or arm as a second body), or
    its face is in the frame (`_face_in_frame`: a face turned away or cut by the frame is never held
    against it) and no detector saw a face there (the person came from an edge region, not from the
    pose detector, whose detections key on faces too)."""
    if _has_face(person, faces):
        return False
    held = [f for f in faces if any(other is not person and face_agrees(other.pose[FACE_POINTS], f.box)
                                    for other in found)]
    if any(in_box(person.pose[FACE_POINTS], f.box).any() for f in held):
        return True  # part of its face is another person's face
    nose = person.pose[:1, :2]
    if any(other is not person and other.mask is not None and _has_face(other, faces)
           and mask_support(other.mask, nose, MASK_SAMPLE * other.radius)[0] >= MASK_THRESHOLD for other in found):
        return True
    return person.source != "pose_detector" and _face_in_frame(person.pose, person.radius, image_shape)


def _face_in_frame(pose_px: np.ndarray, radius: float, image_shape) -> bool:
    """Whether a face box could hold the person's face: its `FACE_POINTS` are all visible and lie at
    least half a face size inside the image (the face size from the body circle's `radius`,
    pixels, and the measured `FACE_TO_RADIUS`; ear-to-ear distances shrink in profile)."""
    face = pose_px[FACE_POINTS]
    if (face[:, -1] < MIN_VISIBILITY).any():
        return False
    half = 0.5 * radius / FACE_TO_RADIUS
    height, width = image_shape[:2]
    return bool((face[:, 0] >= half).all() and (face[:, 0] <= width - half).all()
                and (face[:, 1] >= half).all() and (face[:, 1] <= height - half).all())


def seen_landmarks(pose_px: np.ndarray, image_shape, mask: np.ndarray | None, radius: float) -> np.ndarray:
    """(33,) bool: the pose landmarks `(x, y, ..., visibility)` (pixels) that are seen: confident
    (`pose_confidences`) and, where the person's mask ((H, W) person probability) is given, on
    it (`mask_support` over `MASK_SAMPLE * radius` pixels at least `MASK_THRESHOLD`; `radius`: the
    body circle's, pixels)."""
    seen = pose_confidences(pose_px, image_shape) > 0
    if mask is not None:
        seen &= mask_support(mask, pose_px, MASK_SAMPLE * radius) >= MASK_THRESHOLD
    return seen


def _explained(top: np.ndarray, found: Sequence[_Person]) -> bool:
    """Whether a detection's alignment points (hip centre, top) are those of a person found already."""
    return any(np.linalg.norm(top - p.aux, axis=1).max() < SAME_PERSON * max(p.radius, 1.0) for p in found)


HAND_COUNTS = {"pose_regions": "hand_proposals_pose_wrist", "palms": "palm_detections",
               "proposals": "hand_proposals", "confirmed": "hands_confirmed", "hands": "hands_found",
               "assigned": "hands_assigned", "landmark_calls": "hand_landmark_calls", "palm_calls": "palm_calls"}
"""`MediaPipeDetector.counts`' names for the counts of `hand_search.HandSearch.find` (its
`unassigned` hands are `hands_dropped`)."""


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
      hands_dropped: hands found but given to nobody (`hand_search.HandSearch.find`'s unassigned), so far.
      people_rejected: people found with fewer than `MIN_CONFIDENT_LANDMARKS` seen pose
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
                                        "hand_landmarks": min_hand_confidence, "face_detector": FACE_MIN_SCORE,
                                        "palm_detector": hand_search.PALM_SCORE})
        self._hand_search = hand_search.HandSearch(self._graphs)
        self._hand_counts: dict[str, int] = {}
        self.static_image_mode = bool(static_image_mode)
        self.max_people = max_people
        self.redetect_every = int(redetect_every)
        self.hands_dropped = 0
        self.people_rejected = 0
        self._counts: collections.Counter[str] = collections.Counter()
        self._tracks: list[_Person] = []
        self._track_shape: tuple[int, ...] | None = None
        self._since_search = 0
        self._followed = 0  # video mode: people followed so far (the next `follows` id)

    # --- the stages -----------------------------------------------------------------------------

    def _detections(self, rgb: np.ndarray, window,
                    lane: int = 0) -> tuple[list[tuple[float, np.ndarray]], list[FaceBox]]:
        """One window's BlazePose detections ((score, (2, 2) hip centre and body-circle top, pixels))
        and its BlazeFace full-range faces scoring at least `FACE_MIN_SCORE` (pixels)."""
        x0, y0, x1, y1 = window
        crop = rgb if (x0, y0, x1, y1) == (0, 0, rgb.shape[1], rgb.shape[0]) else \
            np.ascontiguousarray(rgb[y0:y1, x0:x1])
        origin, extent = np.array([x0, y0], np.float64), np.array([x1 - x0, y1 - y0], np.float64)
        poses, faces = [], []
        for detection in self._graphs.process("pose_detector", crop, lane=lane).detections or ():
            points = detection.location_data.relative_keypoints
            top = origin + np.array([(points[i].x, points[i].y) for i in (0, 1)]) * extent
            poses.append((float(detection.score[0]), top))
        for detection in self._graphs.process("face_detector", crop, lane=lane).detections or ():
            if detection.score[0] < FACE_MIN_SCORE:
                continue
            box = detection.location_data.relative_bounding_box
            corners = origin + np.array([(box.xmin, box.ymin), (box.xmin + box.width, box.ymin + box.height)]) * extent
            points = origin + np.array([(p.x, p.y) for p in detection.location_data.relative_keypoints]) * extent
            faces.append(FaceBox(float(detection.score[0]), corners.reshape(4), points))
        return poses, faces

    def _landmarks(self, rgb: np.ndarray, roi: Roi, score: float, lane: int = 0,
                   source: str = "pose_detector") -> _Person | None:
        """The pose landmark model on one region of the full image (MediaPipe crops and rotates it to
        256 x 256 and projects the landmarks and the person mask back to the image), or None (nobody
        there: presence below `MIN_PRESENCE`)."""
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
        mask = result.segmentation_mask
        mask = None if mask is None else np.asarray(mask, np.float32).reshape(height, width)
        return _Person(score, pose, world, aux, mask=mask, source=source)

    def _confirm(self, rgb: np.ndarray, proposals: Sequence[tuple[Roi, float, str]], found: list[_Person],
                 faces: Sequence[FaceBox]) -> None:
        """Each proposal (region, score, source), in turn, through the landmark model twice (from the
        region, then from its own alignment points, as MediaPipe's tracking does), then `_add`ed."""
        firsts = self._graphs.on_two_lanes(
            lambda proposal, lane: self._landmarks(rgb, proposal[0], proposal[1], lane, proposal[2]), proposals)
        for (_, score, source), person in zip(proposals, firsts):
            self._counts[f"proposed_{source}"] += 1
            if person is not None and not any(_same_person(person, p) for p in found):
                person = self._landmarks(rgb, person.roi(), score, source=source) or person
            if person is None:
                self._counts["rejected_no_landmarks"] += 1
            else:
                self._add(person, found, faces, rgb.shape)

    def _from_face(self, rgb: np.ndarray, face: FaceBox, lane: int = 0) -> tuple[_Person | None, bool]:
        """The person whose face `face` is: the landmark model on each of the face's body regions
        (`body_roi_from_face`, `FACE_BODIES` in turn), then on its reading's own region; the first
        reading (the second pass before the first) that agrees with the face (`face_agrees`).
        Returns (that person or None, whether the model found anybody at all)."""
        anybody = False
        for to_hip, to_radius in FACE_BODIES:
            first = self._landmarks(rgb, body_roi_from_face(face, to_hip, to_radius)[1], face.score, lane,
                                    "face_detector")
            if first is None:
                continue
            anybody = True
            second = self._landmarks(rgb, first.roi(), face.score, lane, "face_detector")
            for person in (second, first):
                if person is not None and face_agrees(person.pose[FACE_POINTS], face.box):
                    return person, True
        return None, anybody

    def _add(self, person: _Person, found: list[_Person], faces: Sequence[FaceBox], image_shape) -> None:
        """Append `person` to `found` unless it is a found person again (`_same_person`, or both
        readings' face points in one face box: one face is one person); of the two, the one whose
        face a face box holds is kept, else the first (the more confident proposal)."""
        same = [i for i, p in enumerate(found) if _same_person(person, p) or _same_face_box(person, p, faces)]
        if not same:
            found.append(person)
            self._counts["confirmed"] += 1
            return
        self._counts["rejected_duplicate"] += 1
        i = same[0]
        if _has_face(person, faces) and not _has_face(found[i], faces) and found[i].source != "followed":
            found[i] = person  # the reading its face agrees with replaces the other

    def _search(self, rgb: np.ndarray, found: Sequence[_Person] = (), min_score: float = 0.0) -> list[_Person]:
        """Everyone in the image besides `found` (module docstring): proposals from the pose detector
        and the face detector on every `search_windows` window and (with no `min_score`) from the
        `edge_regions`, confirmed by the landmark model (`_confirm`); then the people whose face
        disagrees with the face detector are left out (`_face_disagrees`)."""
        found = list(found)
        known = len(found)
        height, width = rgb.shape[:2]
        per_window = self._graphs.on_two_lanes(lambda window, lane: self._detections(rgb, window, lane),
                                               search_windows(height, width))
        faces = merge_faces([f for _, window_faces in per_window for f in window_faces
                             if f.score >= max(min_score, FACE_MIN_SCORE)])
        poses = sorted((d for window_poses, _ in per_window for d in window_poses), key=lambda d: -d[0])
        for score, top in poses:  # one at a time: each is skipped where a person found explains it
            if score < min_score:
                continue
            if _explained(top, found):
                self._counts["proposed_pose_detector"] += 1
                self._counts["rejected_duplicate"] += 1
                continue
            self._confirm(rgb, [(roi_from_points(top[0], top[1]), score, "pose_detector")], found, faces)
        matched = set(match_faces([p.pose[FACE_POINTS] for p in found], faces))
        unexplained = [face for j, face in enumerate(faces) if j not in matched]
        for person, anybody in self._graphs.on_two_lanes(lambda face, lane: self._from_face(rgb, face, lane),
                                                          unexplained):
            self._counts["proposed_face_detector"] += 1
            if person is not None:
                self._add(person, found, faces, rgb.shape)
            else:
                self._counts["rejected_face_disagreement" if anybody else "rejected_no_landmarks"] += 1
        if min_score <= 0.0:  # people cut through the face by the edge (no detection score to pass a bar)
            self._confirm(rgb, [(roi, 0.0, "edge_region") for roi in edge_regions(height, width)], found, faces)
            for person in found[known:]:
                if person.source == "edge_region":
                    seen = person.pose[seen_landmarks(person.pose, rgb.shape, person.mask, person.radius), 0]
                    person.narrow = not (seen.size and np.ptp(seen) >= EDGE_MIN_WIDTH * width)
        new = found[known:]
        narrow = [p for p in new if p.narrow]
        kept = [p for p in new if not p.narrow and not _face_disagrees(p, found, faces, rgb.shape)]
        self._counts["rejected_narrow_at_edge"] += len(narrow)
        self._counts["rejected_face_disagreement"] += len(new) - len(kept) - len(narrow)
        self._counts["confirmed"] -= len(new) - len(kept)
        return kept

    def _follow(self, rgb: np.ndarray) -> list[_Person]:
        """Video mode: each followed person's landmarks from the region of its previous ones; the
        search for the others every `redetect_every` frames, when someone is lost, or nobody followed
        (while someone is followed, a new person needs `NEW_PERSON_CONFIDENCE`)."""
        if self._track_shape != rgb.shape:
            self._tracks = []
        people, lost = [], False
        followed = self._graphs.on_two_lanes(
            lambda previous, lane: self._landmarks(rgb, previous.roi(), previous.score, lane, "followed"),
            self._tracks)
        for previous, person in zip(self._tracks, followed):
            self._counts["proposed_followed"] += 1
            if person is None or any(_same_person(person, p) for p in people):
                self._counts["rejected_no_landmarks" if person is None else "rejected_duplicate"] += 1
                lost = lost or person is None
                continue
            self._counts["confirmed"] += 1
            people.append(_smoothed(person, previous))
        self._since_search += 1
        if lost or not people or self._since_search >= self.redetect_every:
            for person in self._search(rgb, people, NEW_PERSON_CONFIDENCE if people else 0.0):
                person.follows, self._followed = self._followed, self._followed + 1
                people.append(person)
            self._since_search = 0
        return people

    def _confidence(self, rgb: np.ndarray, person: _Person) -> np.ndarray:
        """(33,) the person's pose landmark confidences: `pose_confidences`, 0 where unseen
        (`seen_landmarks`)."""
        return pose_confidences(person.pose, rgb.shape) * seen_landmarks(person.pose, rgb.shape, person.mask,
                                                                          person.radius)

    def _detection(self, rgb: np.ndarray, person: _Person, confidence: np.ndarray, hands) -> Detection | None:
        """The person, with its `(left, right)` hands (`hand_search.FoundHand` or None), as a
        `Detection`, or None (too few confident keypoints: counted as rejected)."""
        keypoints = holistic_keypoints(np.column_stack([person.pose[:, :2], confidence]),
                                       *(None if h is None else h.pixels for h in hands), rgb.shape)
        detection = detection_from_keypoints(keypoints, MEDIAPIPE_HOLISTIC, rgb.shape)
        if detection is None:
            self.people_rejected += 1
            return None
        found_by = {"person": person.source} | {f"{side}_hand": h.source for side, h in zip(HAND_ORDER, hands)
                                                if h is not None}
        world_hands = [None if h is None else np.asarray(h.world, np.float64) for h in hands]
        return dataclasses.replace(detection, follows=person.follows, found_by=found_by, world_landmarks=WorldLandmarks(
            pose=np.asarray(person.world, np.float64), left_hand=world_hands[0], right_hand=world_hands[1]))

    # --- the interface --------------------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """What the detector did so far: `proposed_<source>` (regions the landmark model was asked
        about, per source: pose_detector, face_detector, edge_region, followed), `confirmed`
        (people the landmark model found and kept), `rejected_no_landmarks`, `rejected_duplicate`
        (a person found already), `rejected_face_disagreement` (`_face_disagrees`),
        `rejected_narrow_at_edge` (`EDGE_MIN_WIDTH`), and
        `people_rejected` (too few seen landmarks) and `hands_dropped` (the attributes: hands given
        to nobody), and the hand search's (`HAND_COUNTS`)."""
        keys = [f"proposed_{s}" for s in PERSON_SOURCES] + [
            "confirmed", "rejected_no_landmarks", "rejected_duplicate", "rejected_face_disagreement",
            "rejected_narrow_at_edge"]
        counts = {key: int(self._counts[key]) for key in keys}
        counts.update(people_rejected=self.people_rejected, hands_dropped=self.hands_dropped)
        counts.update({name: int(self._hand_counts.get(key, 0)) for key, name in HAND_COUNTS.items()})
        return counts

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
            kept, confidences = [], []
            for person in people:
                if self.max_people is not None and len(kept) >= self.max_people:
                    break
                confidence = self._confidence(rgb, person)
                if np.count_nonzero(confidence) < MIN_CONFIDENT_LANDMARKS:
                    self.people_rejected += 1
                    continue
                kept.append(person)
                confidences.append(confidence)
            hands, hand_counts = self._hand_search.find(rgb, [p.pose for p in kept], confidences)
            self.hands_dropped += hand_counts["unassigned"]
            for key in HAND_COUNTS:
                self._hand_counts[key] = self._hand_counts.get(key, 0) + hand_counts[key]
            detections, followed = [], []
            for person, confidence, its_hands in zip(kept, confidences, hands):
                detection = self._detection(rgb, person, confidence, its_hands)
                if detection is not None:
                    detections.append(detection)
                    followed.append(person)
            kept = followed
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
