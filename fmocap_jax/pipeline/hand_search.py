"""Everyone's hands in one image: hand proposals from the poses and from MediaPipe's palm detector,
confirmed by the hand landmark model, then given one to one to the people's arms.

Proposals (`HandSearch.find`), in this order:

* every person's two pose-wrist regions (`hand_roi_from_pose`: wrist, pinky and
  index knuckles of the pose), where that pose wrist is confident;
* palm detections (`PalmDetectionCpu`: a palm box and 7 keypoints, 0 the wrist, 2 the middle
  finger's knuckle) on the whole image and on each person's region (`person_region`: a square
  around its confident landmarks, where its palms are seen larger than in the whole image's
  192 x 192 input), each turned into a hand region (`hand_roi_from_palm`).

Each region goes through the hand landmark model (`HandLandmarkCpu`): a hand is confirmed where the
model's presence score reaches the `hand_landmarks` threshold (HandLandmarkCpu gates its landmarks
with it and does not output the score itself). A palm seen in two windows is run once
(`distinct_palms`). Each reading is run once more from the region of its own landmarks
(`hand_roi_from_landmarks`; `RERUN` says what that does, measured), which gives its
`reading_stability`. Duplicates (one hand from two proposals: `same_hand`, by landmark overlap) are
merged, the most stable reading kept.

Assignment (`assign_hands_to_arms`), over all people at once: a hand belongs to the arm it
continues. Per hand and (person, side): the gap between the hand's wrist landmark and that pose
wrist in forearm lengths (`forearm_length`), plus `DIRECTION_WEIGHT` times how far the hand's
direction (its wrist to its middle knuckle) turns away from the forearm's (elbow to wrist); the
un-mirrored handedness label (MediaPipe's "Left" is the person's right in a normal photo) only
breaks ties (`LABEL_TIE`). Gaps beyond `MAX_GAP_SEEN` forearms (`MAX_GAP_UNSEEN` where the pose
wrist is not confident: its position is the pose model's guess along the forearm) make the pair
impossible; the one-to-one assignment of least total cost is `scipy.optimize.linear_sum_assignment`.
A hand no arm can take is nobody's (counted in `counts["unassigned"]`).

Measured (t1.jpg of the insightface 0.7.3 package, 1280 x 886, six people round a card table, 7
hands clearly visible; poses from `MediaPipeDetector`): the pose-wrist regions alone confirm 4-5 of
the hands; this search finds all 7 (29 palm detections in 7 windows, poker chips among them, none
confirmed) and gives 4 to their owners' arms; one to a wrong arm: the standing man's hand on the
table goes to the red-shirted man's left arm, whose pose wrist lies on it (a pose error no arm cost
can see); two hands are nobody's (the dark-haired woman's on the table: her pose has no arm there; the right
woman's raised hand: her pose wrist lies at her elbow). On zidane.jpg and bus.jpg it gives the
hands the pose-wrist regions give, to the same arms, and no others. Cost: all palm windows and ~3-4
landmark calls per hand found (t1: 7 palm and 37 landmark calls against 10 landmark calls for the
pose-wrist regions alone).

Graphs: `HandSearch` needs a `MediaPipeGraphs` holding "palm_detector" and "hand_landmarks"; their
thresholds (`THRESHOLDS`): the palm detector at `PALM_SCORE` (low: the landmark model confirms),
the hand landmark model at `HAND_PRESENCE`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ..errors import FmocapError
from .mediapipe_graphs import NUM_HAND_LANDMARKS, NUM_POSE_LANDMARKS, MediaPipeGraphs, Roi

__all__ = [
    "FoundHand",
    "HandSearch",
    "PALM_SCORE",
    "HAND_PRESENCE",
    "THRESHOLDS",
    "assign_hands_to_arms",
    "arm_costs",
    "forearm_length",
    "hand_roi_from_landmarks",
    "hand_roi_from_palm",
    "inside_share",
    "merge_hands",
    "person_region",
    "distinct_palms",
    "label_side",
    "reading_stability",
    "same_hand",
    "square_crop",
]

HAND_WRIST, HAND_MIDDLE_KNUCKLE = 0, 9
"""Hand landmark indices (MediaPipe's 21-point order) of the wrist and the middle finger's knuckle."""
PALM_WRIST, PALM_MIDDLE_KNUCKLE = 0, 2
"""Palm detection keypoint indices of the wrist and the middle finger's knuckle."""
POSE_ARMS = ((11, 13, 15), (12, 14, 16))
"""Pose landmarks of the left and right arm: shoulder, elbow, wrist."""

PALM_SCORE = 0.3
"""The palm detector's score threshold: low, since the hand landmark model confirms every palm (at
0.3 the palm detector on the whole of a 1280 x 886 card-table photo gave 16 detections, poker chips
among them)."""
HAND_PRESENCE = 0.5
"""The hand landmark model's presence threshold (MediaPipe Hands' default)."""
THRESHOLDS = {"palm_detector": PALM_SCORE, "hand_landmarks": HAND_PRESENCE}
"""`MediaPipeGraphs(thresholds=...)` for a `HandSearch`."""

PALM_TO_HAND = 2.6
PALM_SHIFT = 0.5
"""A palm's hand region (`hand_roi_from_palm`): side `PALM_TO_HAND` times the palm box's longer side,
centre `PALM_SHIFT` box sides from the box centre towards the fingers (wrist -> middle knuckle).
The palm box covers the palm, wrist to knuckles; the fingers reach about one palm length beyond the
knuckles, so the whole hand's centre lies about half a box past the box centre, and the region has
the hand at the scale of the landmark model's own regions (the figures of MediaPipe's published
palm-to-hand rect transformation). Measured on the card-table photo's 13 confirmed palms: the hand
landmarks' box spans 0.34-0.65 of the region side (median 0.49), its centre 0.04-0.23 sides from
the region's."""
LANDMARK_ROI_SCALE = 2.2
"""A hand's region from its own landmarks (`hand_roi_from_landmarks`): this many times the longer
side of the landmarks' box in the hand's own frame: the median ratio of a palm's region side to that
box for the hands it gave (measured on the card-table photo: 1.7-3.0, median 2.2), so a re-run sees
the hand at the scale of the palm's regions."""
RERUN = True
"""`HandSearch`'s default: re-run each reading once from its own landmarks' region, keep the second
reading and score the pair's `reading_stability`. Measured on the card-table photo: the re-run moves
the landmarks by 2-10% of the hand's size and a second re-run by 1-4% (it converges), except for a
hand half hidden on the table (10-12% each time). Which hands are found and given to which arm is
the same with or without it on the photos here, but one pose put a wrist at the right woman's elbow
and its region gave a stretched reading of her raised hand (the wrist landmark at the elbow):
stability 0.89 against 0.95-0.96 for the palm detector's readings of that hand, so the merge keeps a
palm's reading (without the re-run it keeps the first, the pose's). It costs one landmark call per
reading (t1: 27 -> 37 calls)."""
PERSON_REGION_SCALE = 1.3
"""A person's palm-search square (`person_region`): this many times the longer side of the box of
its confident pose landmarks (the pose's hand points stop at the knuckles; the fingers, and hands the
pose missed, reach beyond)."""
MIN_PERSON_REGION = 96
"""Person regions are at least this many pixels across (half the palm detector's 192 input: a smaller
region is only blown up)."""
SAME_HAND = 0.2
"""Two hand readings are one hand when their landmarks' median distance is below this share of the
hand's size (the longer side of its landmarks' box)."""
SAME_HAND_INSIDE = 0.5
"""Two readings are one hand when this share of one's landmarks lies inside the other's outline
(two distinct hands side by side, as on the card-table photo, overlap in a few fingertips at most)."""
FOREARM_PER_UPPER_ARM = 0.8
FOREARM_PER_PALM = 2.3
"""`forearm_length`'s lower bounds where the pose's forearm is foreshortened: an adult's forearm
(elbow to wrist) is about 0.8 of the upper arm (shoulder to elbow) and about 2.3 palm lengths (wrist
to middle knuckle), anthropometric averages (forearm ~0.146, upper arm ~0.186, palm ~0.063 of the
body height)."""
MAX_GAP_SEEN = 1.0 / FOREARM_PER_PALM
"""Largest gap between a hand's wrist landmark and a confident pose wrist, in forearm lengths: one
palm length (the pose's wrist and the hand model's are one joint). Measured on the photos here: the
hands given to the right arm lay 0.05-0.23 forearms from its pose wrist; the hands a misplaced pose
wrist reached lay 0.29 and 0.53 away (the right woman's raised hand from the standing man's
misplaced left wrist: nobody's at this bound), and her own misplaced wrist 0.96."""
MAX_GAP_UNSEEN = 1.0
"""The same bound where the pose wrist is not confident: a forearm (the pose model's guess lies
somewhere along it)."""
DIRECTION_WEIGHT = 0.5
"""Weight of the direction term, (1 - cos) / 2 of the angle between elbow -> wrist and the hand's
wrist -> middle knuckle: a hand pointing back along the forearm costs as much as half a forearm of
gap (a wrist bends up to ~80 degrees either way, costing up to ~0.2)."""
LABEL_TIE = 1e-3
"""Cost of a side that disagrees with the hand's un-mirrored handedness label: only breaks ties."""
_IMPOSSIBLE = 1e6  # the cost standing for an impossible pair in linear_sum_assignment


POSE_HAND_POINTS = ((15, 17, 19), (16, 18, 20))
"""Pose landmarks of the left and right hand: wrist, pinky knuckle, index knuckle."""
HAND_ROI_SCALE = 4.0
HAND_ROI_SHIFT = 0.9
"""The hand region from the pose: side and centre (`hand_roi_from_pose`), measured on bus.jpg and
zidane.jpg (the hand landmark model finds the hands it found on Hands' whole-person regions)."""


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


class FoundHand(NamedTuple):
    """One confirmed hand: (21, 2) pixel and (21, 3) world landmarks (metres, the hand's own origin),
    MediaPipe's handedness label ("Left" / "Right", selfie convention), where it was proposed
    ("pose_wrist" | "palm_detector"), and the proposal's score (the pose wrist's confidence, or the
    palm detection's score)."""

    pixels: np.ndarray
    world: np.ndarray
    label: str
    source: str
    score: float


class Palm(NamedTuple):
    """One palm detection in full-image pixels: score, box (x0, y0, x1, y1), (7, 2) keypoints."""

    score: float
    box: np.ndarray
    keypoints: np.ndarray


def _up_rotation(direction: np.ndarray) -> float:
    """The `Roi` rotation that turns `direction` (2,) (pixels, y down) into the region's up."""
    return math.atan2(float(direction[0]), -float(direction[1]))


def hand_roi_from_palm(palm: Palm) -> Roi | None:
    """A palm detection's hand region (`PALM_TO_HAND`, `PALM_SHIFT`): turned so that the wrist ->
    middle knuckle direction is up. None where the palm has no extent or direction."""
    box = np.asarray(palm.box, np.float64)
    keypoints = np.asarray(palm.keypoints, np.float64)
    direction = keypoints[PALM_MIDDLE_KNUCKLE] - keypoints[PALM_WRIST]
    length = float(np.linalg.norm(direction))
    side = float(max(box[2] - box[0], box[3] - box[1]))
    if not (np.isfinite(box).all() and np.isfinite(keypoints).all() and length > 0 and side > 1.0):
        return None
    centre = 0.5 * (box[:2] + box[2:]) + PALM_SHIFT * side * direction / length
    return Roi(float(centre[0]), float(centre[1]), PALM_TO_HAND * side, _up_rotation(direction))


def hand_roi_from_landmarks(pixels: np.ndarray) -> Roi | None:
    """A hand's region from its own (21, 2) pixel landmarks: in the frame turned so that wrist ->
    middle knuckle is up, centred on the landmarks' box, `LANDMARK_ROI_SCALE` times its longer side.
    None where that direction or extent is degenerate."""
    points = np.asarray(pixels, np.float64).reshape(NUM_HAND_LANDMARKS, 2)
    direction = points[HAND_MIDDLE_KNUCKLE] - points[HAND_WRIST]
    length = float(np.linalg.norm(direction))
    if not (np.isfinite(points).all() and length > 0):
        return None
    up = direction / length
    across = np.array([-up[1], up[0]])
    frame = points @ np.column_stack([across, up])  # (21, 2) coordinates along `across` and `up`
    low, high = frame.min(axis=0), frame.max(axis=0)
    side = LANDMARK_ROI_SCALE * float((high - low).max())
    if not side > 1.0:
        return None
    mid = 0.5 * (low + high)
    centre = mid[0] * across + mid[1] * up
    return Roi(float(centre[0]), float(centre[1]), side, _up_rotation(direction))


def person_region(pose_px: np.ndarray, confidence: np.ndarray, image_shape) -> tuple[int, int, int] | None:
    """A person's palm-search square `(x0, y0, side)` in pixels (it may reach outside the image):
    centred on the box of its confident pose landmarks ((33, >= 2) pixels, (33,) confidence),
    `PERSON_REGION_SCALE` times its longer side, at least `MIN_PERSON_REGION`. None without two
    confident landmarks."""
    points = np.asarray(pose_px, np.float64)[:, :2]
    seen = (np.asarray(confidence) > 0) & np.isfinite(points).all(axis=1)
    if np.count_nonzero(seen) < 2:
        return None
    low, high = points[seen].min(axis=0), points[seen].max(axis=0)
    side = max(PERSON_REGION_SCALE * float((high - low).max()), float(MIN_PERSON_REGION))
    side = min(side, 2.0 * max(image_shape[:2]))
    centre = 0.5 * (low + high)
    return int(round(centre[0] - side / 2)), int(round(centre[1] - side / 2)), int(round(side))


def square_crop(rgb: np.ndarray, x0: int, y0: int, side: int) -> np.ndarray:
    """The (side, side, 3) square of `rgb` at top-left (x0, y0), parts outside the image black."""
    height, width = rgb.shape[:2]
    canvas = np.zeros((side, side, 3), np.uint8)
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x0 + side, width), min(y0 + side, height)
    if ix1 > ix0 and iy1 > iy0:
        canvas[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = rgb[iy0:iy1, ix0:ix1]
    return canvas


def hand_size(pixels: np.ndarray) -> float:
    """The longer side of the box of a hand's (21, 2) landmarks, pixels."""
    return float(np.ptp(np.asarray(pixels, np.float64), axis=0).max())


def inside_share(points: np.ndarray, outline: np.ndarray) -> float:
    """The share of (N, 2) `points` inside the convex hull of (M, 2) `outline` points (0 where the
    outline has no area)."""
    from scipy.spatial import Delaunay, QhullError

    try:
        hull = Delaunay(np.asarray(outline, np.float64))
    except (QhullError, ValueError):
        return 0.0
    return float(np.mean(hull.find_simplex(np.asarray(points, np.float64)) >= 0))


def same_hand(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two (21, 2) pixel readings are one hand: their landmarks' median distance under
    `SAME_HAND` of the smaller one's size, or at least `SAME_HAND_INSIDE` of one's landmarks inside
    the other's outline (a reading stretched along the forearm covers the same hand with its
    landmarks in other places)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    gaps = np.linalg.norm(a - b, axis=1)
    if np.median(gaps) < SAME_HAND * max(min(hand_size(a), hand_size(b)), 1.0):
        return True
    return max(inside_share(a, b), inside_share(b, a)) >= SAME_HAND_INSIDE


def merge_hands(hands: Sequence[FoundHand]) -> list[FoundHand]:
    """The hands with duplicates (`same_hand`) removed, the first of each kept, in order."""
    kept: list[FoundHand] = []
    for hand in hands:
        if not any(same_hand(hand.pixels, k.pixels) for k in kept):
            kept.append(hand)
    return kept


def reading_stability(first: np.ndarray, second: np.ndarray) -> float:
    """How well a hand reading holds when the landmark model re-runs on its own region: 1 minus the
    median distance between the two readings' (21, 2) landmarks in hand sizes (of the first), at
    least 0 (1: a fixed point)."""
    gaps = np.linalg.norm(np.asarray(first, np.float64) - np.asarray(second, np.float64), axis=1)
    return float(max(0.0, 1.0 - np.median(gaps) / max(hand_size(first), 1.0)))


def distinct_palms(palms: Sequence[Palm]) -> list[Palm]:
    """The palms, most confident first, without those whose box centre lies in the box of a more
    confident one (one palm seen in two windows)."""
    kept: list[Palm] = []
    for palm in sorted(palms, key=lambda p: -p.score):
        centre = 0.5 * (np.asarray(palm.box[:2]) + np.asarray(palm.box[2:]))
        if not any(_inside_box(centre, other.box) for other in kept):
            kept.append(palm)
    return kept


def forearm_length(pose_px: np.ndarray, side: int, hand_pixels: np.ndarray | None = None) -> float:
    """One arm's forearm length in pixels: the pose's elbow-to-wrist distance, at least
    `FOREARM_PER_UPPER_ARM` upper arms and, given a hand's (21, 2) landmarks, `FOREARM_PER_PALM` of its
    palm lengths (lower bounds for a forearm foreshortened towards the camera)."""
    shoulder, elbow, wrist = (np.asarray(pose_px, np.float64)[i, :2] for i in POSE_ARMS[side])
    length = max(float(np.linalg.norm(wrist - elbow)), FOREARM_PER_UPPER_ARM * float(np.linalg.norm(elbow - shoulder)))
    if hand_pixels is not None:
        hand = np.asarray(hand_pixels, np.float64)
        length = max(length, FOREARM_PER_PALM * float(np.linalg.norm(hand[HAND_MIDDLE_KNUCKLE] - hand[HAND_WRIST])))
    return length


def arm_costs(hand_pixels: Sequence[np.ndarray], sides_of_labels: Sequence[int | None],
              poses: Sequence[np.ndarray], confidences: Sequence[np.ndarray]) -> np.ndarray:
    """(H, P, 2) cost of giving each hand to each person's left (0) / right (1) arm; `np.inf` where
    impossible (module docstring: gap in forearm lengths, direction, label tie).

    Args:
      hand_pixels: per hand, (21, 2) landmarks in pixels (MediaPipe's order, wrist first).
      sides_of_labels: per hand, the side (0 left, 1 right) its un-mirrored handedness label says,
        or None (no tie-break).
      poses: per person, (33, >= 2) pose landmarks in pixels (MediaPipe's order).
      confidences: per person, (33,) landmark confidence (0: not seen).
    An arm with neither elbow nor wrist confident takes no hand.
    """
    costs = np.full((len(hand_pixels), len(poses), 2), np.inf)
    for p, (pose, confidence) in enumerate(zip(poses, confidences)):
        pose = np.asarray(pose, np.float64)
        confidence = np.asarray(confidence, np.float64)
        if pose.shape[0] != NUM_POSE_LANDMARKS or confidence.shape != (NUM_POSE_LANDMARKS,):
            raise ValueError(f"pose {p}: expected (33, >= 2) landmarks and (33,) confidences, "
                             f"got {pose.shape} and {confidence.shape}")
        for side, (_, elbow_i, wrist_i) in enumerate(POSE_ARMS):
            wrist_seen, elbow_seen = confidence[wrist_i] > 0, confidence[elbow_i] > 0
            elbow, wrist = pose[elbow_i, :2], pose[wrist_i, :2]
            if not (wrist_seen or elbow_seen) or not np.isfinite([elbow, wrist]).all():
                continue
            forearm = wrist - elbow
            bound = MAX_GAP_SEEN if wrist_seen else MAX_GAP_UNSEEN
            for h, hand in enumerate(hand_pixels):
                hand = np.asarray(hand, np.float64)
                length = forearm_length(pose, side, hand)
                if not length > 0:
                    continue
                gap = float(np.linalg.norm(hand[HAND_WRIST] - wrist)) / length
                if gap > bound:
                    continue
                pointing = hand[HAND_MIDDLE_KNUCKLE] - hand[HAND_WRIST]
                norms = float(np.linalg.norm(forearm) * np.linalg.norm(pointing))
                cosine = float(forearm @ pointing) / norms if norms > 0 else 1.0
                label = sides_of_labels[h]
                costs[h, p, side] = (gap + DIRECTION_WEIGHT * 0.5 * (1.0 - cosine)
                                     + (LABEL_TIE if label is not None and label != side else 0.0))
    return costs


def assign_hands_to_arms(costs: np.ndarray) -> list[tuple[int, int] | None]:
    """The one-to-one assignment of hands to (person, side) of least total cost (`arm_costs`' (H, P, 2),
    `np.inf` impossible): per hand its (person, side), or None (nobody's)."""
    costs = np.asarray(costs, np.float64)
    if costs.ndim != 3 or costs.shape[2] != 2:
        raise ValueError(f"costs: expected (hands, people, 2), got {costs.shape}")
    hands, people = costs.shape[:2]
    result: list[tuple[int, int] | None] = [None] * hands
    if hands == 0 or people == 0:
        return result
    from scipy.optimize import linear_sum_assignment

    flat = costs.reshape(hands, 2 * people)
    rows, cols = linear_sum_assignment(np.where(np.isfinite(flat), flat, _IMPOSSIBLE))
    for h, c in zip(rows, cols):
        if np.isfinite(flat[h, c]):
            result[h] = (int(c // 2), int(c % 2))
    return result


def label_side(label: str) -> int | None:
    """The person's side (0 left, 1 right) of MediaPipe's handedness label in a normal photo ("Left"
    is the person's right), None for another label."""
    return {"Left": 1, "Right": 0}.get(label)


class HandSearch:
    """Everyone's hands in an image (module docstring).

    Args:
      graphs: a `MediaPipeGraphs` holding "palm_detector" and "hand_landmarks" (`THRESHOLDS`).
      rerun: run each confirmed hand once more from its own landmarks' region (`RERUN`).
    Attributes:
      last_hands, last_owners: the last `find`'s distinct hands and per hand its (person, side) or
        None (the hands given to nobody included).
    Raises:
      FmocapError: the graphs lack one of the two.
    """

    def __init__(self, graphs: MediaPipeGraphs, *, rerun: bool = RERUN):
        blank = np.zeros((32, 32, 3), np.uint8)
        try:
            graphs.process("palm_detector", blank)
            graphs.process("hand_landmarks", blank, Roi(16.0, 16.0, 32.0, 0.0))
        except KeyError as exc:
            raise FmocapError(f"the hand search needs the MediaPipe graph {exc}: build the graphs with "
                              "MediaPipeGraphs(thresholds=hand_search.THRESHOLDS)") from None
        self._graphs = graphs
        self.rerun = bool(rerun)
        self.last_hands: list[FoundHand] = []
        self.last_owners: list[tuple[int, int] | None] = []

    def palms(self, rgb: np.ndarray, window: tuple[int, int, int] | None = None, lane: int = 0) -> list[Palm]:
        """Palm detections on the whole image, or on the square `window` (x0, y0, side), in pixels."""
        height, width = rgb.shape[:2]
        if window is None:
            image, (x0, y0, sx, sy) = rgb, (0, 0, width, height)
        else:
            x0, y0, side = window
            image, sx, sy = np.ascontiguousarray(square_crop(rgb, x0, y0, side)), side, side
        result = self._graphs.process("palm_detector", image, lane=lane)
        found = []
        for detection in result.detections or ():
            box = detection.location_data.relative_bounding_box
            corners = np.array([x0 + box.xmin * sx, y0 + box.ymin * sy,
                                x0 + (box.xmin + box.width) * sx, y0 + (box.ymin + box.height) * sy])
            keypoints = np.array([(x0 + k.x * sx, y0 + k.y * sy) for k in detection.location_data.relative_keypoints])
            if keypoints.shape == (7, 2):
                found.append(Palm(float(detection.score[0]), corners, keypoints))
        return found

    def landmarks(self, rgb: np.ndarray, roi: Roi, lane: int = 0):
        """The hand landmark model on one region: ((21, 2) pixels, (21, 3) metres, label) or None."""
        if roi is None or not roi.size > 1.0:
            return None
        result = self._graphs.process("hand_landmarks", rgb, roi, lane)
        if result.landmarks is None or result.world_landmarks is None or result.handedness is None:
            return None
        height, width = rgb.shape[:2]
        pixels = np.array([(p.x * width, p.y * height) for p in result.landmarks.landmark])
        world = np.array([(p.x, p.y, p.z) for p in result.world_landmarks.landmark])
        if pixels.shape != (NUM_HAND_LANDMARKS, 2) or not np.isfinite(pixels).all():
            return None
        return pixels, world, result.handedness.classification[0].label

    def _confirm(self, rgb: np.ndarray, roi: Roi, lane: int):
        """A region's hand: ((21, 2) pixels, (21, 3) metres, label, stability) or None. With `rerun`,
        the reading is run once more from its own landmarks' region (`hand_roi_from_landmarks`) and
        that second reading is kept (the first where the second loses the hand), its stability
        `reading_stability` of the two; without, stability 1."""
        first = self.landmarks(rgb, roi, lane)
        if first is None or not self.rerun:
            return None if first is None else (*first, 1.0)
        second = self.landmarks(rgb, hand_roi_from_landmarks(first[0]), lane)
        if second is None:
            return (*first, 0.0)
        return (*second, reading_stability(first[0], second[0]))

    def find(self, rgb: np.ndarray, poses: Sequence[np.ndarray], confidences: Sequence[np.ndarray]):
        """Everyone's hands in an RGB uint8 image.

        Args:
          rgb: (H, W, 3) uint8 RGB image.
          poses: per person, (33, >= 2) pose landmarks (x, y in pixels, ...; MediaPipe's order).
          confidences: per person, (33,) confidence (0: not seen).
        Returns:
          (per person `(left, right)` of `FoundHand` or None, counts): "proposals" (regions run
          through the landmark model: "pose_regions" + the palms kept), "palms" (palm detections in
          all windows), "confirmed" (readings the landmark model gave), "hands" (distinct hands),
          "assigned", "unassigned" (hands given to nobody), "landmark_calls" and "palm_calls" (graph
          runs).
        Raises:
          FmocapError: not an (H, W, 3) uint8 image, or poses and confidences of different lengths.
        """
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or 0 in rgb.shape:
            raise FmocapError(f"the hand search needs an (H, W, 3) uint8 RGB image, got {rgb.dtype} {rgb.shape}")
        if len(poses) != len(confidences):
            raise FmocapError(f"{len(poses)} poses but {len(confidences)} confidence arrays")
        rgb = np.ascontiguousarray(rgb)
        poses = [np.asarray(p, np.float64) for p in poses]
        confidences = [np.asarray(c, np.float64) for c in confidences]
        for p, (pose, confidence) in enumerate(zip(poses, confidences)):
            if pose.ndim != 2 or pose.shape[0] != NUM_POSE_LANDMARKS or pose.shape[1] < 2 \
                    or confidence.shape != (NUM_POSE_LANDMARKS,):
                raise FmocapError(f"person {p}: expected (33, >= 2) pose landmarks and (33,) confidences, "
                                  f"got {pose.shape} and {confidence.shape}")

        items = []  # (region, source, proposal score)
        for pose, confidence in zip(poses, confidences):  # the pose-wrist regions
            for side in (0, 1):
                wrist = POSE_ARMS[side][2]
                if confidence[wrist] > 0 and (roi := hand_roi_from_pose(pose, side)) is not None:
                    items.append((roi, "pose_wrist", float(confidence[wrist])))
        pose_regions = len(items)
        windows = [None] + [w for w in (person_region(p, c, rgb.shape) for p, c in zip(poses, confidences))
                            if w is not None]
        palms = [p for found_in in self._graphs.on_two_lanes(lambda w, lane: self.palms(rgb, w, lane), windows)
                 for p in found_in]
        items += [(roi, "palm_detector", p.score) for p in distinct_palms(palms)
                  if (roi := hand_roi_from_palm(p)) is not None]

        def confirm(item, lane):
            roi, source, score = item
            reading = self._confirm(rgb, roi, lane)
            return None if reading is None else (FoundHand(*reading[:3], source, score), reading[3])

        readings = [r for r in self._graphs.on_two_lanes(confirm, items) if r is not None]
        readings.sort(key=lambda r: -r[1])  # the most stable reading of a hand is kept
        hands = merge_hands([hand for hand, _ in readings])
        costs = arm_costs([h.pixels for h in hands], [label_side(h.label) for h in hands], poses, confidences)
        owners = assign_hands_to_arms(costs)
        people: list[list[FoundHand | None]] = [[None, None] for _ in poses]
        for hand, owner in zip(hands, owners):
            if owner is not None:
                people[owner[0]][owner[1]] = hand
        assigned = sum(o is not None for o in owners)
        counts = {"proposals": len(items), "pose_regions": pose_regions, "palms": len(palms),
                  "confirmed": len(readings), "hands": len(hands), "assigned": assigned,
                  "unassigned": len(hands) - assigned, "palm_calls": len(windows),
                  "landmark_calls": len(items) + (len(readings) if self.rerun else 0)}
        self.last_hands, self.last_owners = hands, owners
        return [tuple(p) for p in people], counts


def _inside_box(point: np.ndarray, box: np.ndarray) -> bool:
    return bool(box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3])
