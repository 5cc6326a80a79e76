"""The MediaPipe detector on real photos with several people (needs mediapipe).

Photos: scikit-image's astronaut (one woman, upper body), matplotlib's grace_hopper (one woman,
upper body), coffee (no one) and, from the ultralytics 8.4.190 wheel (conftest's `ultralytics_photos`),
zidane.jpg (1280 x 720: two men, cut by the
bottom edge) and bus.jpg (810 x 1080: two whole men in front of a bus; a third walks out on the
right, his face cut by the image edge; a fourth is cut by the left edge). Positions were read by eye
from the detector's drawn skeletons.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mediapipe")
cv2 = pytest.importorskip("cv2")

from fmocap_jax.pipeline import mediapipe_detector as mpd  # noqa: E402
from fmocap_jax.pipeline import hand_search as hs  # noqa: E402
from fmocap_jax.pipeline import mediapipe_graphs as mpg  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:SymbolDatabase.GetPrototype:UserWarning")

@pytest.fixture(scope="module")
def detector():
    with mpd.MediaPipeDetector() as det:
        yield det


@pytest.fixture(scope="module")
def astronaut() -> np.ndarray:
    from skimage import data

    return np.ascontiguousarray(data.astronaut()[:, :, ::-1])


@pytest.fixture(scope="module")
def found(detector, ultralytics_photos, astronaut):
    """Each photo's detections (one search each, shared by the tests)."""
    import matplotlib.cbook
    from skimage import data

    with matplotlib.cbook.get_sample_data("grace_hopper.jpg") as f:
        grace = cv2.imdecode(np.frombuffer(f.read(), np.uint8), cv2.IMREAD_COLOR)
    photos = dict(ultralytics_photos, astronaut=astronaut, grace_hopper=grace,
                  coffee=np.ascontiguousarray(data.coffee()[:, :, ::-1]))
    return {name: (image, detector(image)) for name, image in photos.items()}


def _noses(detections) -> np.ndarray:
    return np.array(sorted(d.keypoints[0, :2].tolist() for d in detections))


def _iou(a, b) -> float:
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    w = max(0.0, min(ax + aw, bx + bw) - max(ax, bx))
    h = max(0.0, min(ay + ah, by + bh) - max(ay, by))
    return w * h / (aw * ah + bw * bh - w * h)


def _assert_distinct(detections):
    for i, a in enumerate(detections):
        for b in detections[i + 1:]:
            assert _iou(a.body_box, b.body_box) < 0.6
            assert np.linalg.norm(a.keypoints[0, :2] - b.keypoints[0, :2]) > 50


def _assert_facing_camera(person):
    """The person's left shoulder and hip on the image's right (a person facing the camera)."""
    kp = person.keypoints
    assert kp[11, 0] > kp[12, 0] and kp[11, 2] > 0 and kp[12, 2] > 0
    world = person.world_landmarks.pose
    assert world[11, 0] > world[12, 0]  # world x points to the image's right


def test_zidane_two_people(found):
    image, people = found["zidane"]
    assert len(people) == 2
    _assert_distinct(people)
    noses = _noses(people)
    np.testing.assert_allclose(noses[:, 0], [600, 1000], atol=60)  # the two men's noses, measured: x ~ 600 and ~ 1000
    assert 300 <= noses[0, 1] <= 400 and 150 <= noses[1, 1] <= 260
    for person in people:
        _assert_facing_camera(person)


def test_bus_the_three_whole_men(found):
    """The two whole men in front of the bus, each once, and the man walking out on the right, his
    face cut by the edge (BlazePose's detector keys on faces, so he comes from an `edge_regions`
    region): inside the image's right quarter, down to his shoes, a knee and an ankle seen."""
    image, people = found["bus"]
    assert len(people) == 3
    _assert_distinct(people)
    walking = [p for p in people if p.body_box[0] > 0.75 * image.shape[1]]
    assert len(walking) == 1, [p.body_box for p in people]
    walking = walking[0]
    assert walking.body_box[3] > 350 and walking.body_box[1] + walking.body_box[3] > 800  # down to the shoes
    assert np.count_nonzero(walking.keypoints[[25, 27, 26, 28], 2]) >= 2  # knees and ankles
    noses = _noses(people)
    for expected in ([146, 447], [291, 451]):
        assert np.linalg.norm(noses - expected, axis=1).min() < 25, noses
    for person in people:
        if abs(person.keypoints[0, 0] - 146) < 25 or abs(person.keypoints[0, 0] - 291) < 25:
            _assert_facing_camera(person)
            assert person.body_box[3] > 350  # head to feet: whole
            assert np.count_nonzero(person.keypoints[:33, 2]) >= 25


def test_one_person_portraits_and_empty_images(found, detector):
    for name in ("astronaut", "grace_hopper"):
        image, people = found[name]
        assert len(people) == 1, name
        _assert_facing_camera(people[0])
    nose = found["astronaut"][1][0].keypoints[0]
    assert 195 <= nose[0] <= 250 and 105 <= nose[1] <= 150
    assert found["coffee"][1] == []
    assert detector(np.full((480, 640, 3), 128, np.uint8)) == []


def test_landmarks_outside_the_image_or_unseen_have_no_confidence(found):
    for name, (image, people) in found.items():
        height, width = image.shape[:2]
        for person in people:
            pose = person.keypoints[:33]
            confident = pose[:, 2] > 0
            assert np.count_nonzero(confident) >= mpd.MIN_CONFIDENT_LANDMARKS
            assert np.all(pose[confident, 2] >= mpd.MIN_VISIBILITY)
            x, y = pose[confident, 0], pose[confident, 1]
            assert np.all((x > -0.03 * width) & (x < 1.03 * width) & (y > -0.03 * height) & (y < 1.03 * height))
    # zidane's men are cut by the bottom edge: their ankles are not confident.
    for person in found["zidane"][1]:
        assert np.all(person.keypoints[[27, 28], 2] == 0)


def test_world_landmarks_and_hands(found, detector):
    """Every detection carries world landmarks of the documented shapes (a hand's world array only
    where its 2D hand is given); the centre man of bus.jpg has a hand found in his region."""
    assert isinstance(detector.hands_dropped, int) and detector.hands_dropped >= 0
    assert isinstance(detector.people_rejected, int) and detector.people_rejected >= 0
    hands = 0
    for image, people in found.values():
        for person in people:
            world = person.world_landmarks
            assert world.pose.shape == (33, 4) and world.pose.dtype == np.float64
            assert np.isfinite(world.pose).all() and np.all((world.pose[:, 3] >= 0) & (world.pose[:, 3] <= 1))
            assert world.pose[0, 1] < world.pose[23, 1]  # y down: the nose above the hips
            for side, array in enumerate((world.left_hand, world.right_hand)):
                assert (array is None) == (person.hand_boxes[side] is None)
                if array is not None:
                    hands += 1
                    assert array.shape == (21, 3) and np.abs(array).max() < 0.3  # metres, about the hand
                    points = person.keypoints[33 + 21 * side:54 + 21 * side, :2]
                    gap = np.linalg.norm(points[0] - person.keypoints[mpd.POSE_WRISTS[side], :2])
                    # within the hand search's loosest bound: one forearm (an unseen pose wrist)
                    assert gap <= hs.forearm_length(person.keypoints[:33], side, points) + 1e-6
    assert hands >= 1


def test_crops_map_back_to_the_image(detector, astronaut):
    """The same person found on a crop, or in a larger image, has the same pixel keypoints (up to the
    model's own few pixels); the landmark model on the same region gives the same keypoints exactly."""
    full = detector(astronaut)[0].keypoints
    for (y0, y1, x0, x1) in ((40, 512, 20, 480), (0, 400, 0, 400)):
        (person,) = detector(np.ascontiguousarray(astronaut[y0:y1, x0:x1]))
        kp = person.keypoints
        both = (kp[:33, 2] > 0) & (full[:33, 2] > 0)
        gaps = np.linalg.norm(kp[:33, :2][both] + [x0, y0] - full[:33, :2][both], axis=1)
        assert both.sum() >= 8 and np.median(gaps) < 12
        assert np.linalg.norm(kp[0, :2] + [x0, y0] - full[0, :2]) < 15
    large = np.full((720, 1280, 3), 114, np.uint8)  # the search's windows: placed at (600, 100)
    large[100:612, 600:1112] = astronaut
    (person,) = detector(large)
    assert np.linalg.norm(person.keypoints[0, :2] - [600, 100] - full[0, :2]) < 15
    # Exactly: the landmark model on one region (x 20..420, y 130..530) of the image and of a crop
    # from (10, 10) that holds the same pixels (both end at the image's edge).
    rgb = np.ascontiguousarray(astronaut[:, :, ::-1])
    roi = mpd.roi_from_points((220.0, 330.0), (220.0, 130.0))._replace(size=400.0)
    with mpg.quiet_native_stderr():
        whole = detector._landmarks(rgb, roi, 1.0)
        crop = detector._landmarks(np.ascontiguousarray(rgb[10:, 10:]), roi._replace(cx=210.0, cy=320.0), 1.0)
    np.testing.assert_allclose(crop.pose[:, :2] + [10, 10], whole.pose[:, :2], atol=0.01)
    np.testing.assert_allclose(crop.world, whole.world, atol=1e-4)


def test_other_image_formats(detector, astronaut):
    nose = detector(astronaut)[0].keypoints[0, :2]
    gray = cv2.cvtColor(astronaut, cv2.COLOR_BGR2GRAY)
    bgra = cv2.cvtColor(astronaut, cv2.COLOR_BGR2BGRA)
    for image in (gray, bgra, astronaut.astype(np.uint16) * 257):
        (person,) = detector(image)
        assert np.linalg.norm(person.keypoints[0, :2] - nose) < 20


def test_max_people(found, ultralytics_photos):
    with mpd.MediaPipeDetector(max_people=1) as det:
        (person,) = det(ultralytics_photos["zidane"])
    assert any(np.linalg.norm(person.keypoints[0, :2] - p.keypoints[0, :2]) < 5 for p in found["zidane"][1])


def test_video_mode_follows_shifting_people_steadily(ultralytics_photos, found):
    """bus.jpg shifted 3 px to the right per frame, 10 frames: the same people in every frame, each
    person's keypoints moving with the image, the body box on that person (IoU >= 0.6 with the still
    image's box, shifted) with a steady height, and each keeping its `follows` id (the run's warm
    start of a fit from its previous frame relies on it).

    The box is the extent of the confident landmarks, so its width follows whichever foot or hand is
    outermost and confident: measured here, the front man's width changes by up to 22% from one frame
    to the next after a JPEG re-encode of the photo (up to 21% between still images), and by 14% on
    another processor; the width is no measure of steadiness. Head to feet stays confident, so the
    height changes by at most 2.1% a frame (6 variants: the photo, JPEG 95 and 85, 0.5 and 1 px
    sub-pixel shifts, a blur); the IoU with the shifted still box was at least 0.72 over them."""
    image = ultralytics_photos["bus"]
    # the man cut by the right edge is split across both edges by the roll: the two in front
    reference = [p for p in found["bus"][1] if p.body_box[0] + p.body_box[2] < image.shape[1] - 1]
    assert len(reference) == 2
    with mpd.MediaPipeDetector(static_image_mode=False, redetect_every=15) as det:
        frames = [det(np.roll(image, 3 * i, axis=1)) for i in range(10)]
    assert all(len(people) >= len(reference) for people in frames), [len(p) for p in frames]
    assert all(p.follows is None for p in reference)  # still images: nobody is followed
    for start in reference:
        heights, ids = [], []
        for i, people in enumerate(frames):
            person = min(people, key=lambda p: np.linalg.norm(p.keypoints[0, :2] - start.keypoints[0, :2] - [3 * i, 0]))
            both = (person.keypoints[:33, 2] > 0) & (start.keypoints[:33, 2] > 0)
            shift = np.median(person.keypoints[:33][both, :2] - start.keypoints[:33][both, :2], axis=0)
            np.testing.assert_allclose(shift, [3 * i, 0], atol=4.0)
            assert _iou(person.body_box, start.body_box + [3 * i, 0, 0, 0]) >= 0.6, (i, person.body_box, start.body_box)
            heights.append(person.body_box[3])
            ids.append(person.follows)
        assert ids[0] is not None and ids == [ids[0]] * len(ids), ids
        assert np.all(np.abs(np.diff(heights)) / np.asarray(heights)[:-1] <= 0.06), heights


def test_no_phantoms_in_a_letterboxed_portrait(detector, astronaut):
    """The astronaut scaled to 480 rows and centred on a 640 x 480 grey canvas, shifted 2 px a frame:
    the landmark model read extra "people" off her suit (a badge as a face, upside-down bodies at
    her belt: 2-5 a frame before `_phantom`). One person in every frame, still and in video mode."""
    small = cv2.resize(astronaut, (480, 480), interpolation=cv2.INTER_AREA)
    canvas = np.full((480, 640, 3), 114, np.uint8)
    canvas[:, 80:560] = small
    frames = [cv2.warpAffine(canvas, np.float32([[1, 0, 2 * i - 8], [0, 1, 0]]), (640, 480),
                             borderValue=(114, 114, 114)) for i in range(9)]
    assert [len(detector(f)) for f in frames] == [1] * len(frames)
    with mpd.MediaPipeDetector(static_image_mode=False) as video:
        assert [len(video(f)) for f in frames] == [1] * len(frames)


def test_two_lanes_give_the_one_lane_results(ultralytics_photos, found, monkeypatch):
    """The graphs' independent calls run on two lanes at once (`MediaPipeGraphs.on_two_lanes`: hands, the people
    followed, the search's windows); every call on lane 0, one after the other, gives the same
    detections, to the bit: zidane's two men still, and in video mode over 4 shifted frames."""
    image = ultralytics_photos["zidane"]
    frames = [np.roll(image, 3 * i, axis=1) for i in range(4)]

    def run(det, images):
        return [[(d.keypoints, d.world_landmarks, d.follows) for d in det(f)] for f in images]

    with mpd.MediaPipeDetector(static_image_mode=False) as video:
        concurrent = [[(d.keypoints, d.world_landmarks, None) for d in found["zidane"][1]]] + run(video, frames)
    monkeypatch.setattr(mpg.MediaPipeGraphs, "on_two_lanes",
                        lambda self, work, items: [work(item, 0) for item in items])
    with mpd.MediaPipeDetector() as still, mpd.MediaPipeDetector(static_image_mode=False) as video:
        sequential = run(still, [image]) + run(video, frames)
    assert [len(people) for people in concurrent] == [len(people) for people in sequential] == [2] * 5
    for people, again in zip(concurrent, sequential):
        for (keypoints, world, follows), (keypoints_1, world_1, follows_1) in zip(people, again):
            np.testing.assert_array_equal(keypoints, keypoints_1)
            assert follows == follows_1
            for part in ("pose", "left_hand", "right_hand"):
                a, b = getattr(world, part), getattr(world_1, part)
                assert (a is None) == (b is None)
                if a is not None:
                    np.testing.assert_array_equal(a, b)


def test_no_phantoms_join_a_followed_video(ultralytics_photos, tmp_path):
    """zidane.jpg scaled to 640 x 360 on a 640 x 480 canvas, shifted 2 px a frame, through an MP4
    (32 frames): the two men in every frame. A re-search at the detector's 0.3 had added a face in
    the crowd with a body drawn across both men, and a "person" between them (scores 0.30-0.34),
    then followed them to the end (`NEW_PERSON_CONFIDENCE`)."""
    from fmocap_jax.pipeline.sources import open_source

    small = cv2.resize(ultralytics_photos["zidane"], (640, 360), interpolation=cv2.INTER_AREA)
    canvas = np.full((480, 640, 3), 114, np.uint8)
    canvas[60:420] = small
    writer = cv2.VideoWriter(str(tmp_path / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    for i in range(32):
        writer.write(cv2.warpAffine(canvas, np.float32([[1, 0, 2 * i - 32], [0, 1, 0]]), (640, 480),
                                    borderValue=(114, 114, 114)))
    writer.release()
    with mpd.MediaPipeDetector(static_image_mode=False) as video:
        counts = [len(video(frame.image)) for frame in open_source(tmp_path / "clip.mp4").frames()]
    assert counts == [2] * 32, counts


T1_FACES = {"rachel": (60, 285, 98), "monica": (267, 174, 103), "ross": (460, 293, 117),
            "chandler": (729, 357, 112), "tall_man": (881, 78, 123), "phoebe": (1120, 289, 108)}
"""t1.jpg's six faces: full-range face detector boxes `(x, y, side)`, pixels (the first five on the
whole image, Phoebe's in a search window). Ross, Chandler, Monica, the tall man and Phoebe have their
laps hidden by the table (Monica's and the tall man's by the people in front of them too)."""


@pytest.fixture(scope="module")
def t1_people(detector, insightface_t1):
    """t1.jpg's detections, by the name of the face box each nose lies in."""
    people = detector(insightface_t1)
    named = {}
    for person in people:
        x, y = person.keypoints[0, :2]
        names = [n for n, (fx, fy, side) in T1_FACES.items() if fx <= x <= fx + side and fy <= y <= fy + side]
        assert len(names) == 1, (x, y)
        named[names[0]] = person
    return people, named


def test_t1_everyone_round_the_card_table(t1_people):
    """Six people, each with the face points in its own face box: the tall man standing behind (missed
    while only the pose detector proposed people) and Monica, whose pose face points lay on her neck
    from the pose detector's region, both come from their faces."""
    people, named = t1_people
    assert len(people) == 6 and set(named) == set(T1_FACES)
    _assert_distinct(people)
    assert {p.found_by["person"] for p in people} <= {"pose_detector", "face_detector", "edge_region"}
    for name, person in named.items():
        x, y, side = T1_FACES[name]
        face = person.keypoints[[0, 2, 5, 9, 10], :2]  # nose, eyes, mouth corners
        assert (face >= [x, y]).all() and (face <= [x + side, y + side]).all(), name


def test_t1_landmarks_off_the_persons_mask_are_unseen(t1_people):
    """Seen = visible, in the image and on the person's own mask. Measured: both shoulders seen for
    all but the tall man (his mask, from a region built from his face, also covers Phoebe and leaves
    out his left side); the seated people's elbows and wrists on the table seen; Ross's knees
    (behind the table's edge, off his mask) unseen, their x and y kept (Monica's, behind Ross, come
    out unseen on their own, one of them on the edge of her mask)."""
    _, named = t1_people
    for name, person in named.items():
        kp = person.keypoints
        if name != "tall_man":
            assert (kp[[11, 12], 2] > 0).all(), name
        if name in ("rachel", "ross", "chandler", "phoebe"):
            assert (kp[[13, 14, 15, 16], 2] > 0).all(), name
    kp = named["ross"].keypoints
    assert (kp[[25, 26], 2] == 0).all() and np.isfinite(kp[[25, 26], :2]).all() and (kp[[25, 26], :2] != 0).all()


@pytest.mark.xfail(strict=True, reason="MediaPipe folds seated people's hidden knees onto their own visible arms "
                   "(on their own mask: Chandler's at visibility 0.67 and 0.79), and the tall man's mask misses "
                   "his left shoulder; the person masks cannot tell self-occlusion or who is in front")
def test_t1_every_table_hidden_knee_unseen_and_every_shoulder_seen(t1_people):
    _, named = t1_people
    for name, person in named.items():
        assert (person.keypoints[[11, 12], 2] > 0).all(), name
        if name != "rachel":
            assert (person.keypoints[[25, 26], 2] == 0).all(), name
