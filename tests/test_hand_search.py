"""Tests of the hand search (`pipeline.hand_search`): its regions, merging and arm assignment on arrays
everywhere; the real models on photos where mediapipe imports.

Photos: t1.jpg from the insightface 0.7.3 source package (1280 x 886: six people round a card table,
seven hands clearly visible), and zidane.jpg / bus.jpg (conftest's `ultralytics_photos`). The hands'
positions and owners were read by eye from the search's drawn overlay.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmocap_jax.errors import FmocapError
from fmocap_jax.pipeline import hand_search as hs

pytestmark = pytest.mark.filterwarnings("ignore:SymbolDatabase.GetPrototype:UserWarning")


# --- arrays ---------------------------------------------------------------------------------------

def _hand(wrist, direction=(0.0, -1.0), palm=40.0) -> np.ndarray:
    """(21, 2) pixel landmarks of an open hand: the wrist at `wrist`, the fingers along `direction`
    (unit), the middle knuckle (9) `palm` pixels from the wrist."""
    up = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    across = np.array([-up[1], up[0]])
    points = [np.zeros(2)]
    for finger, offset in enumerate((-0.6, -0.3, 0.0, 0.3, 0.6)):  # thumb, index, middle, ring, pinky
        for joint in range(4):
            along = palm * (0.5 if finger == 0 else 1.0) + joint * 0.3 * palm
            points.append(along * up + offset * palm * across)
    points = np.array(points)
    points[9] = palm * up  # the middle finger's knuckle
    return np.asarray(wrist, np.float64) + points


def _pose(left_elbow, left_wrist, right_elbow, right_wrist, shoulder_offset=(0.0, -100.0)) -> np.ndarray:
    """(33, 2) pixel pose: the arms given, each shoulder `shoulder_offset` from its elbow, the rest at the
    shoulders' centre."""
    pose = np.zeros((33, 2))
    for (shoulder, elbow, wrist), e, w in zip(hs.POSE_ARMS, (left_elbow, right_elbow), (left_wrist, right_wrist)):
        pose[elbow], pose[wrist] = e, w
        pose[shoulder] = np.asarray(e, np.float64) + shoulder_offset
    pose[[i for i in range(33) if not pose[i].any()]] = 0.5 * (pose[11] + pose[12])
    pose[[17, 19, 21]] = pose[15]
    pose[[18, 20, 22]] = pose[16]
    return pose


def _seen(*unseen: int) -> np.ndarray:
    confidence = np.ones(33)
    confidence[list(unseen)] = 0.0
    return confidence


def test_palm_region_is_shifted_towards_the_fingers_and_turned_upright():
    box = np.array([100.0, 200.0, 160.0, 260.0])  # 60 px palm, centre (130, 230)
    up = hs.Palm(0.9, box, np.array([[130, 255], [0, 0], [130, 205], [0, 0], [0, 0], [0, 0], [0, 0]], float))
    roi = hs.hand_roi_from_palm(up)
    assert roi.size == pytest.approx(hs.PALM_TO_HAND * 60)
    assert (roi.cx, roi.cy) == pytest.approx((130, 230 - hs.PALM_SHIFT * 60))
    assert roi.rotation == pytest.approx(0.0)
    right = up._replace(keypoints=np.array([[105, 230], [0, 0], [155, 230]] + [[0, 0]] * 4, float))
    roi = hs.hand_roi_from_palm(right)  # fingers to the image's right: the region turned a quarter clockwise
    assert (roi.cx, roi.cy) == pytest.approx((130 + hs.PALM_SHIFT * 60, 230))
    assert roi.rotation == pytest.approx(math.pi / 2)
    assert hs.hand_roi_from_palm(up._replace(keypoints=np.zeros((7, 2)))) is None  # no direction


def test_landmark_region_follows_the_hand():
    hand = _hand((300, 400), direction=(1.0, 0.0))
    roi = hs.hand_roi_from_landmarks(hand)
    low, high = hand.min(axis=0), hand.max(axis=0)
    assert (roi.cx, roi.cy) == pytest.approx(tuple(0.5 * (low + high)))
    assert roi.size == pytest.approx(hs.LANDMARK_ROI_SCALE * (high - low).max())
    assert roi.rotation == pytest.approx(math.pi / 2)
    assert hs.hand_roi_from_landmarks(np.zeros((21, 2))) is None


def test_person_region():
    pose = np.zeros((33, 2))
    pose[:, 0], pose[:, 1] = np.linspace(100, 300, 33), np.linspace(200, 300, 33)
    x0, y0, side = hs.person_region(pose, np.ones(33), (600, 800, 3))
    assert side == round(hs.PERSON_REGION_SCALE * 200)
    assert (x0 + side / 2, y0 + side / 2) == pytest.approx((200, 250), abs=1)
    assert hs.person_region(pose[:, :2] * 0.01, np.ones(33), (600, 800, 3))[2] == hs.MIN_PERSON_REGION
    assert hs.person_region(pose, _seen(*range(32)), (600, 800, 3)) is None  # one landmark seen


def test_square_crop_pads_outside_the_image():
    rgb = np.full((10, 20, 3), 7, np.uint8)
    crop = hs.square_crop(rgb, -5, 5, 10)
    assert crop.shape == (10, 10, 3)
    assert (crop[:5, 5:] == 7).all() and (crop[:, :5] == 0).all() and (crop[5:] == 0).all()


def test_same_hand_and_merging():
    a = _hand((100, 100))
    assert hs.same_hand(a, a + 3.0)
    assert not hs.same_hand(a, a + 200.0)
    beside = _hand((150, 100))  # a second hand next to it
    assert not hs.same_hand(a, beside)
    stretched = a.copy()  # the same hand read with its wrist far down the forearm
    stretched[0] += (0, 60)
    stretched[1:] = a[0] + (a[1:] - a[0]) * 1.05 + (0, -5)
    assert hs.same_hand(a, stretched)
    first, second, third = (hs.FoundHand(p, np.zeros((21, 3)), "Left", "pose_wrist", 1.0) for p in (a, a + 2.0, beside))
    assert hs.merge_hands([first, second, third]) == [first, third]
    assert hs.inside_share(a, np.zeros((21, 2))) == 0.0  # an outline without area


def test_reading_stability_and_palms_seen_twice():
    a = _hand((100, 100))
    assert hs.reading_stability(a, a) == 1.0
    assert hs.reading_stability(a, a + 1000.0) == 0.0
    palm = hs.Palm(0.5, np.array([0.0, 0.0, 50.0, 50.0]), np.zeros((7, 2)))
    again = palm._replace(score=0.9, box=palm.box + 5.0)
    other = palm._replace(box=palm.box + 100.0)
    assert hs.distinct_palms([palm, again, other]) == [again, other]


def test_forearm_length_lower_bounds():
    pose = _pose((100, 200), (100, 210), (300, 200), (300, 300))  # left forearm foreshortened to 10 px
    assert hs.forearm_length(pose, 1) == pytest.approx(100)
    assert hs.forearm_length(pose, 0) == pytest.approx(hs.FOREARM_PER_UPPER_ARM * 100)
    hand = _hand((100, 210), palm=50)
    assert hs.forearm_length(pose, 0, hand) == pytest.approx(hs.FOREARM_PER_PALM * 50)


def test_each_hand_goes_to_the_arm_it_continues():
    """Two people side by side, arms hanging; the hands given in shuffled order, the handedness labels
    all wrong: each hand goes to the wrist it continues, one to one."""
    people = [_pose((260, 300), (260, 400), (140, 300), (140, 400)),
              _pose((560, 300), (560, 400), (440, 300), (440, 400))]
    confidences = [_seen(), _seen()]
    wrists = [(440, 405), (140, 405), (560, 405), (260, 405)]  # B right, A right, B left, A left
    hands = [_hand(w, direction=(0, 1)) for w in wrists]
    wrong_labels = [0, 0, 1, 1]
    owners = hs.assign_hands_to_arms(hs.arm_costs(hands, wrong_labels, people, confidences))
    assert owners == [(1, 1), (0, 1), (1, 0), (0, 0)]


def test_one_to_one_assignment_and_the_bound():
    """Two readings at one wrist: the arm takes one of them, the other is nobody's (each arm takes at
    most one hand); a hand past the bound is nobody's."""
    person = _pose((260, 300), (260, 400), (140, 300), (140, 400))
    hands = [_hand((260, 405), (0, 1)), _hand((265, 410), (0, 1)), _hand((700, 700), (0, 1))]
    owners = hs.assign_hands_to_arms(hs.arm_costs(hands, [None] * 3, [person], [_seen()]))
    assert owners[2] is None
    assert sorted(o for o in owners[:2] if o is not None) == [(0, 0)]  # one of the two, the other unassigned
    far = _hand((260, 400 + 100 * (hs.MAX_GAP_SEEN + 0.1)), (0, 1))
    assert hs.assign_hands_to_arms(hs.arm_costs([far], [None], [person], [_seen()])) == [None]


def test_an_unseen_wrist_gets_a_hand_where_its_forearm_points():
    """The pose's guessed wrist (not confident) still takes a hand within `MAX_GAP_UNSEEN` forearms; an
    arm with neither elbow nor wrist seen takes none."""
    person = _pose((260, 300), (260, 400), (140, 300), (140, 400))
    gap = 0.5 * (hs.MAX_GAP_SEEN + hs.MAX_GAP_UNSEEN)  # between the two bounds
    hand = _hand((260, 400 + 100 * gap), (0, 1))
    assert hs.assign_hands_to_arms(hs.arm_costs([hand], [None], [person], [_seen()])) == [None]
    assert hs.assign_hands_to_arms(hs.arm_costs([hand], [None], [person], [_seen(15)])) == [(0, 0)]
    assert hs.assign_hands_to_arms(hs.arm_costs([hand], [None], [person], [_seen(13, 15)])) == [None]


def test_direction_and_label_break_ties():
    """Two arms whose wrists are both next to the hand: the one whose forearm the hand continues wins;
    with nothing else to choose, the un-mirrored label does."""
    from_above = _pose((300, 300), (300, 400), (0, 0), (0, 0))  # left forearm pointing down
    from_below = _pose((0, 0), (0, 0), (300, 500), (300, 400))  # right forearm pointing up
    hand = _hand((300, 410), (0, 1))  # fingers down
    owners = hs.assign_hands_to_arms(hs.arm_costs([hand], [None], [from_above, from_below],
                                                   [_seen(12, 14, 16), _seen(11, 13, 15)]))
    assert owners == [(0, 0)]
    both = _pose((300, 300), (300, 400), (300, 300), (300, 400))  # both arms on one line
    for label, side in (("Left", 1), ("Right", 0)):
        costs = hs.arm_costs([hand], [hs.label_side(label)], [both], [_seen()])
        assert hs.assign_hands_to_arms(costs) == [(0, side)]
    assert hs.label_side("Other") is None


def test_assignment_shapes():
    assert hs.assign_hands_to_arms(np.zeros((0, 3, 2))) == []
    assert hs.assign_hands_to_arms(np.zeros((2, 0, 2))) == [None, None]
    with pytest.raises(ValueError, match="hands, people, 2"):
        hs.assign_hands_to_arms(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="pose 0"):
        hs.arm_costs([_hand((0, 0))], [None], [np.zeros((17, 2))], [np.ones(17)])


class _NoGraphs:
    """A stand-in for `MediaPipeGraphs` holding none of the graphs."""

    def process(self, name, rgb, roi=None, lane=0):
        raise KeyError(name)


class _BlankGraphs:
    """A stand-in for `MediaPipeGraphs` whose graphs find nothing."""

    def process(self, name, rgb, roi=None, lane=0):
        from types import SimpleNamespace

        return SimpleNamespace(detections=None, landmarks=None, world_landmarks=None, handedness=None)

    def on_two_lanes(self, work, items):
        return [work(item, 0) for item in items]


def test_bad_inputs_are_one_line_errors():
    with pytest.raises(FmocapError, match="palm_detector"):
        hs.HandSearch(_NoGraphs())
    search = hs.HandSearch(_BlankGraphs())
    with pytest.raises(FmocapError, match="uint8 RGB"):
        search.find(np.zeros((10, 10), np.uint8), [], [])
    with pytest.raises(FmocapError, match="confidence arrays"):
        search.find(np.zeros((10, 10, 3), np.uint8), [np.zeros((33, 4))], [])
    with pytest.raises(FmocapError, match="person 0"):
        search.find(np.zeros((10, 10, 3), np.uint8), [np.zeros((33, 4))], [np.ones(5)])
    people, counts = search.find(np.zeros((10, 10, 3), np.uint8), [np.zeros((33, 4))], [np.zeros(33)])
    assert people == [(None, None)] and counts["hands"] == 0 and counts["palm_calls"] == 1


# --- the real models on photos --------------------------------------------------------------------

@pytest.fixture(scope="module")
def searched(insightface_t1, ultralytics_photos):
    """Per photo: (the MediaPipe detector's detections, HandSearch's per-person hands, counts)."""
    pytest.importorskip("mediapipe")
    from fmocap_jax.pipeline.mediapipe_detector import MediaPipeDetector
    from fmocap_jax.pipeline.mediapipe_graphs import MediaPipeGraphs, quiet_native_stderr

    graphs = MediaPipeGraphs(hs.THRESHOLDS)
    search = hs.HandSearch(graphs)
    results = {}
    try:
        with MediaPipeDetector() as detector:
            for name, image in dict(ultralytics_photos, t1=insightface_t1).items():
                detections = detector(image)
                rgb = np.ascontiguousarray(image[:, :, ::-1])
                with quiet_native_stderr():
                    people, counts = search.find(rgb, [d.keypoints[:33, :2] for d in detections],
                                                 [d.keypoints[:33, 2] for d in detections])
                results[name] = (detections, people, counts)
                results[f"{name}_all_hands"] = search.last_hands
    finally:
        graphs.close()
    return results


def _person(detections, nose, tolerance=60.0) -> int:
    gaps = [np.linalg.norm(d.keypoints[0, :2] - nose) for d in detections]
    noses = [d.keypoints[0, :2].round() for d in detections]
    assert gaps and min(gaps) < tolerance, f"nobody with the nose near {nose}: noses {noses}"
    return int(np.argmin(gaps))


def _covering(hand: hs.FoundHand, point) -> bool:
    """Whether `point` (pixels) lies in the box of the hand's landmarks."""
    return bool(np.all(hand.pixels.min(axis=0) <= point) and np.all(point <= hand.pixels.max(axis=0)))


def _hand_at(people, point):
    """(person, side) of the given hand whose landmarks' box holds `point`, or None."""
    for p, pair in enumerate(people):
        for side, hand in enumerate(pair):
            if hand is not None and _covering(hand, point):
                return p, side
    return None


T1_OWNED = {  # a point on the hand (pixels) -> its owner's nose and side, read by eye
    "the left woman's left hand, holding cards": ((220, 470), (127, 343), 0),
    "the centre man's raised right hand": ((650, 450), (524, 359), 1),
    "the red-shirted man's right hand, holding a chip": ((725, 550), (777, 423), 1),
    "the right woman's left hand, holding cards": ((1225, 600), (1160, 339), 0),
}
T1_OTHERS = {
    "the standing man's right hand on the table": (952, 630),
    "the right woman's raised right hand": (1030, 480),
    "the dark-haired woman's right hand on the table": (330, 645),
}


def test_t1_hands_found_and_given_to_their_arms(searched):
    """All 7 clearly visible hands found, no poker chip among them; the four whose owner's arm the pose
    follows go to that person and side; the right woman's raised right hand goes to her or to nobody
    (her pose wrist lies at her elbow, a forearm away; the standing man's pose put his left wrist half a
    forearm from it). Not asserted, a pose error: the standing man's hand on the table goes to the
    red-shirted man's left (his pose puts that wrist on it). The dark-haired woman's hand on the table
    is nobody's (her pose has no arm there)."""
    detections, people, counts = searched["t1"]
    for what, (wrist, nose, side) in T1_OWNED.items():
        assert _hand_at(people, wrist) == (_person(detections, nose), side), what
    assert 7 <= counts["hands"] <= 8  # the seven, at most one more reading
    assert counts["confirmed"] >= counts["hands"] and counts["palms"] > counts["hands"]  # chips not confirmed
    raised = _hand_at(people, T1_OTHERS["the right woman's raised right hand"])
    assert raised in (None, (_person(detections, (1160, 339)), 1))
    for what, point in T1_OTHERS.items():  # found, given to someone or to nobody
        assert sum(_covering(hand, point) for hand in searched["t1_all_hands"]) == 1, what
    assert counts["unassigned"] <= 2


def test_photos_keep_the_hands_the_pose_wrists_give(searched):
    """Every hand the detector's own route gives (its pose-wrist regions) is given to the same person
    and side by the search (zidane.jpg's pointing hand, bus.jpg's centre man's two), and on these
    photos nobody gets another hand."""
    for name in ("zidane", "bus"):
        detections, people, _ = searched[name]
        before = after = 0
        for detection, pair in zip(detections, people):
            for side, hand in enumerate(pair):
                rows = detection.keypoints[33 + 21 * side:54 + 21 * side]
                after += hand is not None
                if rows[:, 2].any():
                    before += 1
                    assert hand is not None, (name, side)
                    assert np.linalg.norm(hand.pixels[0] - rows[0, :2]) < 0.5 * hs.hand_size(rows[:, :2]), name
        assert after == before, name
    assert sum(h is not None for pair in searched["bus"][1] for h in pair) == 2
    bus_centre = _person(searched["bus"][0], (291, 451), 25)
    assert all(h is not None for h in searched["bus"][1][bus_centre])
    for _, people, _ in (searched[name] for name in ("zidane", "bus", "t1")):
        for pair in people:
            for hand in pair:
                if hand is not None:
                    assert hand.pixels.shape == (21, 2) and hand.world.shape == (21, 3)
                    assert hand.source in ("pose_wrist", "palm_detector") and hand.label in ("Left", "Right")
                    assert np.abs(hand.world).max() < 0.3  # metres, about the hand
