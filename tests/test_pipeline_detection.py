"""Detections: OpenPose JSON files, the box rules, and linking people across frames into tracks."""

import json

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from fmocap_jax.errors import FmocapError
from fmocap_jax.integration.keypoints import OPENPOSE_BODY25_HANDS as OP
from fmocap_jax.pipeline.detection import (
    body_box_from_points,
    detection_from_keypoints,
    hand_box_from_points,
)
from fmocap_jax.pipeline.openpose import OpenPoseFolder, read_openpose_frame, write_openpose_frame
from fmocap_jax.pipeline import tracking
from fmocap_jax.pipeline.tracking import DEFAULT_MAX_GAP, Tracker, link_tracks

SHAPE = (480, 640, 3)
BODY = OP.part_mask("body")
LEFT = OP.part_mask("left_hand")
RIGHT = OP.part_mask("right_hand")


def person(cx, cy, height=200.0, seed=0):
    """(67, 3) keypoints of a synthetic person standing at (cx, cy) (box centre), `height` pixels tall:
    body points scattered over a 0.4 x 1 box, each hand's points within 0.1 of a wrist."""
    rng = np.random.default_rng(seed)
    kp = np.zeros((OP.num_keypoints, 3))
    kp[BODY, 0] = rng.uniform(-0.2, 0.2, BODY.sum())
    kp[BODY, 1] = rng.uniform(-0.5, 0.5, BODY.sum())
    body = kp[BODY]
    body[0, :2], body[1, :2] = [-0.2, -0.5], [0.2, 0.5]  # pin the extent to exactly 0.4 x 1
    kp[BODY] = body
    for mask, wrist in ((LEFT, 7), (RIGHT, 4)):
        kp[mask, :2] = body[wrist, :2] + rng.uniform(-0.05, 0.05, (mask.sum(), 2))
    kp[:, :2] = kp[:, :2] * height + [cx, cy]
    kp[:, 2] = rng.uniform(0.5, 1.0, len(kp))
    return kp


def det(kp):
    return detection_from_keypoints(kp, OP, SHAPE)


# --- OpenPose JSON ---------------------------------------------------------------------------------


def test_openpose_round_trip(tmp_path):
    path = tmp_path / "img_keypoints.json"
    people = [person(200, 240, seed=1), person(450, 240, height=150, seed=2)]
    write_openpose_frame(path, people)
    data = json.loads(path.read_text())
    assert data["version"] == 1.3 and len(data["people"]) == 2
    entry = data["people"][0]
    assert entry["person_id"] == [-1] and entry["face_keypoints_2d"] == [] and entry["pose_keypoints_3d"] == []
    assert [len(entry[k]) for k in ("pose_keypoints_2d", "hand_left_keypoints_2d", "hand_right_keypoints_2d")] \
        == [75, 63, 63]
    assert entry["pose_keypoints_2d"][:3] == list(people[0][0])
    assert not list(tmp_path.glob(".*tmp"))  # atomic write leaves no temporary file

    read = read_openpose_frame(path, SHAPE)
    assert len(read) == 2
    for d, kp in zip(read, people):
        assert d.keypoint_set is OP
        np.testing.assert_array_equal(d.keypoints, kp)
        np.testing.assert_allclose(d.body_box, body_box_from_points(kp[BODY], SHAPE))
        assert d.hand_boxes[0] is not None and d.hand_boxes[1] is not None


def test_openpose_no_people(tmp_path):
    path = tmp_path / "empty_keypoints.json"
    write_openpose_frame(path, [])
    assert json.loads(path.read_text()) == {"version": 1.3, "people": []}
    assert read_openpose_frame(path, SHAPE) == []


def test_openpose_people_sorted_by_area(tmp_path):
    path = tmp_path / "f_keypoints.json"
    heights = [100.0, 300.0, 200.0]
    write_openpose_frame(path, [person(100 + 200 * i, 240, height=h, seed=i) for i, h in enumerate(heights)])
    read = read_openpose_frame(path, SHAPE)
    areas = [d.body_box[2] * d.body_box[3] for d in read]
    assert areas == sorted(areas, reverse=True)
    assert [round(d.body_box[3] / 1.1) for d in read] == [300, 200, 100]


def test_openpose_missing_hands(tmp_path):
    kp = person(300, 240)
    write_openpose_frame(tmp_path / "a_keypoints.json", [kp])
    data = json.loads((tmp_path / "a_keypoints.json").read_text())
    del data["people"][0]["hand_left_keypoints_2d"]
    data["people"][0]["hand_right_keypoints_2d"] = []
    (tmp_path / "a_keypoints.json").write_text(json.dumps(data))
    (d,) = read_openpose_frame(tmp_path / "a_keypoints.json", SHAPE)
    assert d.hand_boxes == (None, None)
    assert np.all(d.keypoints[LEFT | RIGHT] == 0)
    np.testing.assert_array_equal(d.keypoints[BODY], kp[BODY])


def _write_raw(path, people):
    path.write_text(json.dumps({"version": 1.3, "people": people}))
    return path


@pytest.mark.parametrize("people, needle", [
    ([{"pose_keypoints_2d": [1.0] * 54}], "54 values, expected 75 (a BODY_18/COCO"),
    ([{"pose_keypoints_2d": [1.0] * 75, "hand_left_keypoints_2d": [1.0] * 60}], "'hand_left_keypoints_2d' has 60"),
    ([{"pose_keypoints_2d": ["a"] * 75}], "not numbers"),
    ([{"face_keypoints_2d": []}], "no 'pose_keypoints_2d'"),
    ([[1, 2]], "not a JSON object"),
])
def test_openpose_wrong_contents(tmp_path, people, needle):
    path = _write_raw(tmp_path / "bad_keypoints.json", people)
    with pytest.raises(FmocapError) as err:
        read_openpose_frame(path, SHAPE)
    message = str(err.value)
    assert needle in message and "bad_keypoints.json" in message and "\n" not in message


@pytest.mark.parametrize("text, needle", [('{"people": [', "invalid JSON"), ("[1, 2]", "no 'people' list"),
                                          (None, "cannot read")])
def test_openpose_unreadable(tmp_path, text, needle):
    path = tmp_path / "broken_keypoints.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(FmocapError) as err:
        read_openpose_frame(path, SHAPE)
    assert needle in str(err.value) and "broken_keypoints.json" in str(err.value) and "\n" not in str(err.value)


def test_openpose_nan_is_missing(tmp_path):
    kp = person(300, 240)
    flat = kp.reshape(-1).tolist()
    body = flat[:75]
    body[0] = body[1] = float("nan")  # point 0 (x, y NaN), point 1 (confidence null)
    body[5] = None
    good = {"pose_keypoints_2d": body, "hand_left_keypoints_2d": [float("nan")] * 63,
            "hand_right_keypoints_2d": flat[138:]}
    nearly_empty = {"pose_keypoints_2d": [float("nan")] * 69 + flat[69:75]}  # 2 finite body points
    path = tmp_path / "nan_keypoints.json"
    path.write_text(json.dumps({"people": [good, nearly_empty]}))  # json writes NaN as a bare NaN
    (d,) = read_openpose_frame(path, SHAPE)
    assert np.isfinite(d.keypoints).all()
    assert np.all(d.keypoints[[0, 1]] == 0) and np.all(d.keypoints[LEFT] == 0)
    assert d.hand_boxes[0] is None and d.hand_boxes[1] is not None
    np.testing.assert_allclose(d.body_box, body_box_from_points(kp[BODY][2:], SHAPE))


def test_openpose_write_refuses_wrong_shape(tmp_path):
    with pytest.raises(ValueError, match="expected \\(67, 3\\)"):
        write_openpose_frame(tmp_path / "x_keypoints.json", [np.zeros((25, 3))])


def test_folder_by_name(tmp_path):
    write_openpose_frame(tmp_path / "cat_keypoints.json", [person(300, 240, seed=3)])
    write_openpose_frame(tmp_path / "dog_keypoints.json", [])
    write_openpose_frame(tmp_path / "emu_keypoints.json", [person(300, 240), person(100, 240)])
    (tmp_path / "notes.json").write_text("{}")
    folder = OpenPoseFolder(tmp_path)
    assert len(folder.files) == 3
    assert len(folder.detections(5, "emu.jpg", SHAPE)) == 2  # name wins over position
    assert len(folder.detections(0, "emu", SHAPE)) == 2
    assert folder.detections(2, "dog.png", SHAPE) == []  # a file with no people: no detections
    np.testing.assert_array_equal(folder.detections(1, "cat.jpg", SHAPE)[0].keypoints, person(300, 240, seed=3))
    assert folder.detections(7, "yak.jpg", SHAPE) is None  # no name matches, index past the files
    assert folder.file_for(1, "yak.jpg").name == "dog_keypoints.json"  # position (3 files, 3 frames)
    assert OpenPoseFolder(tmp_path, num_frames=4).file_for(1, "yak.jpg") is None  # counts differ


def test_folder_by_video_naming(tmp_path):
    for i in (0, 1, 3):  # frame 2 has no file
        write_openpose_frame(tmp_path / f"clip_{i:012d}_keypoints.json", [person(100 + 50 * i, 240)])
    folder = OpenPoseFolder(tmp_path)
    assert folder.file_for(3, "frame_0003").name == "clip_000000000003_keypoints.json"
    assert folder.file_for(1, "clip_000000000001").name == "clip_000000000001_keypoints.json"
    assert folder.detections(2, "frame_0002", SHAPE) is None  # no position fallback for video files
    (d,) = folder.detections(3, "frame_0003", SHAPE)
    assert d.keypoints[0, 0] == person(250, 240)[0, 0]


def test_folder_by_index(tmp_path):
    for i in range(3):
        write_openpose_frame(tmp_path / f"{i:04d}_keypoints.json", [person(100 + 100 * i, 240)] * (i + 1))
    folder = OpenPoseFolder(tmp_path, num_frames=3)
    assert [len(folder.detections(i, f"IMG_{i}", SHAPE)) for i in range(3)] == [1, 2, 3]
    assert folder.detections(3, "IMG_3", SHAPE) is None


def test_folder_missing_or_empty(tmp_path):
    with pytest.raises(FmocapError, match="does not exist"):
        OpenPoseFolder(tmp_path / "nowhere")
    (tmp_path / "a.json").write_text("{}")
    with pytest.raises(FmocapError, match="holds no \\*_keypoints.json"):
        OpenPoseFolder(tmp_path)


# --- boxes ----------------------------------------------------------------------------------------


def test_body_box_margin_and_clip():
    pts = np.array([[100, 50, 0.9], [300, 450, 0.8], [200, 200, 0.01], [150, 100, 0.7]], float)
    np.testing.assert_allclose(body_box_from_points(pts, SHAPE), [90, 30, 220, 440])  # low confidence ignored
    np.testing.assert_allclose(body_box_from_points(pts, (400, 250)), [90, 30, 160, 370])  # clipped
    assert body_box_from_points(pts[:2], SHAPE) is None  # 2 confident points: too few
    assert body_box_from_points(pts + [700, 0, 0], SHAPE) is None  # right of the image


def test_hand_box_margin():
    pts = np.array([[100, 100, 0.9], [140, 110, 0.9], [120, 125.5, 0.9]], float)
    # extent 40 x 25.5: margin int(0.2 * 40) = 8 on each side
    np.testing.assert_allclose(hand_box_from_points(pts, SHAPE), [92, 92, 56, 41.5])
    np.testing.assert_allclose(hand_box_from_points(pts - [95, 0, 0], SHAPE), [0, 92, 53, 41.5])
    pts[2, 2] = 0.0
    assert hand_box_from_points(pts, SHAPE) is None


def test_detection_from_keypoints():
    kp = person(300, 240)
    kp[RIGHT, 2] = 0.0
    kp[3] = np.nan
    d = det(kp)
    assert np.isfinite(d.keypoints).all() and np.all(d.keypoints[3] == 0)
    np.testing.assert_allclose(d.hand_boxes[0], hand_box_from_points(kp[LEFT], SHAPE))
    assert d.hand_boxes[1] is None
    kp[BODY, 2] = 0.0
    kp[:2, 2] = 1.0
    assert det(kp) is None
    with pytest.raises(ValueError, match="expected \\(67, 3\\)"):
        detection_from_keypoints(np.zeros((25, 3)), OP, SHAPE)


# --- tracking -------------------------------------------------------------------------------------


def test_tracks_of_people_crossing():
    """A walks right, B (the same pose, 10 px lower) walks left, 20 px a frame each, crossing
    between frames 10 and 11; each frame's detections come in alternating order."""
    frames, truth = [], []
    for t in range(22):
        a, b = person(320 + 20 * (t - 10.5), 240), person(320 - 20 * (t - 10.5), 250)
        order = [0, 1] if t % 2 else [1, 0]
        frames.append([det([a, b][i]) for i in order])
        truth.append(order)
    # matching frame 11 against frame 10's positions alone would swap the two: A at 11 is nearer
    # B at 10 than A at 10
    a10, b10 = (frames[10][truth[10].index(w)].keypoints for w in (0, 1))
    a11 = frames[11][truth[11].index(0)].keypoints
    assert np.linalg.norm(a11[:, :2] - b10[:, :2], axis=1).max() < np.linalg.norm(a11[:, :2] - a10[:, :2], axis=1).min()
    ids = link_tracks(frames)
    first = {who: tid for who, tid in zip(truth[0], ids[0])}
    assert sorted(first.values()) == [0, 1]
    for t in range(22):
        assert ids[t] == [first[who] for who in truth[t]], t


def test_track_ends_and_new_person_gets_new_id():
    a, b = det(person(150, 240, seed=1)), det(person(450, 240, seed=2))
    frames = [[a]] * 5 + [[]] * 3 + [[b]] * 3 + [[]] * 12 + [[a, b]]
    ids = link_tracks(frames, max_gap=10)
    assert ids[:5] == [[0]] * 5 and ids[5:8] == [[]] * 3
    assert ids[8:11] == [[1]] * 3  # far from A's track: a new person
    assert ids[11:23] == [[]] * 12
    assert ids[23] == [2, 3]  # both tracks ended (12 frames unseen > max_gap)


def test_a_change_of_image_size_ends_every_track():
    """A folder of unrelated photos: the same person position in two photos of different sizes is
    not one track (and `--smooth` never averages them); the same size continues the track."""
    a = det(person(150, 240, seed=1))
    frames = [[a], [a], [a], [a]]
    assert link_tracks(frames) == [[0]] * 4
    assert link_tracks(frames, image_sizes=[(480, 640), (480, 640), (600, 512), (600, 512)]) == [[0], [0], [1], [1]]
    assert link_tracks(frames, image_sizes=[None] * 4) == [[0]] * 4
    tracker = Tracker()
    assert [tracker.update(f, size) for f, size in zip(frames, [(480, 640), (512, 512), None, (512, 512)])] == \
        [[0], [1], [1], [1]]


def test_short_gap_keeps_id():
    walk = [det(person(100 + 10 * t, 240)) for t in range(20)]
    frames = [[walk[t]] if not 5 <= t < 12 else [] for t in range(20)]  # 7 frames unseen
    assert [i for f in link_tracks(frames, max_gap=7) for i in f] == [0] * 13
    assert [i for f in link_tracks(frames, max_gap=6) for i in f] == [0] * 5 + [1] * 8
    # a stationary person reappearing after the gap
    frames = [[walk[0]]] * 3 + [[]] * 4 + [[walk[0]], [walk[0], walk[15]]]
    assert link_tracks(frames, max_gap=4) == [[0]] * 3 + [[]] * 4 + [[0], [0, 1]]


def test_tracker_online_matches_batch_and_is_deterministic():
    rng = np.random.default_rng(0)
    frames = []
    for t in range(60):
        people = [det(person(100 + 3 * t + 200 * k + rng.normal(0, 2), 240 + rng.normal(0, 2), seed=k))
                  for k in range(3) if rng.random() > 0.2]
        frames.append([people[i] for i in rng.permutation(len(people))])
    tracker = Tracker()
    online = [tracker.update(f) for f in frames]
    assert online == link_tracks(frames) == link_tracks(frames)
    assert tracker.frame == 59 and tracker.num_tracks == 3
    assert all(len(set(f)) == len(f) for f in online)
    assert link_tracks([]) == [] and link_tracks([[], []]) == [[], []]


def test_link_tracks_work_is_linear_in_frames(monkeypatch):
    """Each frame solves one assignment of the live tracks against its detections: a long video costs
    no more per frame than a short one (ended tracks are dropped, nothing is re-linked)."""
    frames = [[det(person(100 + 0.5 * t + 200 * k, 240, seed=k)) for k in range(3)] for t in range(300)]
    frames = frames * 10  # 3000 frames, 3 people, who jump back every 300 frames (new tracks)
    shapes = []

    def counting(cost):
        shapes.append(cost.shape)
        return linear_sum_assignment(cost)

    monkeypatch.setattr(tracking, "linear_sum_assignment", counting)
    ids = link_tracks(frames)
    assert len(ids) == 3000 and all(len(f) == 3 for f in ids)
    assert len(shapes) == 2999  # one assignment a frame after the first
    # at most the 3 people's tracks plus those ended by the last jump, still within max_gap
    assert max(t for t, _ in shapes) <= 6 and {d for _, d in shapes} == {3}
    assert sum(t * d for t, d in shapes) <= 3000 * 3 * 3 + 10 * DEFAULT_MAX_GAP * 3 * 3


def test_tracker_rejects_bad_arguments():
    with pytest.raises(ValueError):
        Tracker(max_gap=-1)
    with pytest.raises(ValueError):
        Tracker(max_cost=0)
