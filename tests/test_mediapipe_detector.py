"""Tests of the MediaPipe detector: the landmark mapping, image conversion, search windows, regions
and the video filter everywhere; the real models where mediapipe imports (`.venv` has it). Real photos with several people: test_mediapipe_real_photos.py.

Real images: scikit-image's astronaut (512 x 512, shipped inside the package, no download), an
upper-body portrait; its face, nose and shoulders were located once by eye. Its hands are not
visible (MediaPipe finds none), so real hand detection is exercised on our own rendered body.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from fmocap_jax.errors import FmocapError
from fmocap_jax.integration.keypoints import MEDIAPIPE_HOLISTIC
from fmocap_jax.pipeline import mediapipe_detector as mpd
from fmocap_jax.pipeline import mediapipe_graphs as mpg
from fmocap_jax.pipeline import person_search as ps
from fmocap_jax.pipeline.detection import detection_from_keypoints

pytestmark = pytest.mark.filterwarnings("ignore:SymbolDatabase.GetPrototype:UserWarning")

LEFT_HAND = slice(33, 54)
RIGHT_HAND = slice(54, 75)


def _pose(left_wrist=(0.7, 0.6), right_wrist=(0.3, 0.6), visibility=0.9) -> np.ndarray:
    """(33, 3) normalised pose landmarks, all at the image centre but for the two wrists."""
    pose = np.tile([0.5, 0.5, visibility], (33, 1))
    pose[15, :2], pose[16, :2] = left_wrist, right_wrist
    return pose


def _hand(wrist, size=0.05) -> np.ndarray:
    """(21, 2) normalised hand landmarks: the wrist, then the fingers spread over `size` above it."""
    fingers = np.linspace([-size / 2, -size / 2], [size / 2, -size], 20)
    return np.vstack([wrist, np.asarray(wrist) + fingers])


# --- the mapping, without mediapipe -------------------------------------------------------------


def test_pose_rows_are_the_pose_and_its_confidence():
    rng = np.random.default_rng(0)
    pose = rng.uniform(0.0, 1.0, (33, 3)) * [640, 480, 1]
    kp = mpd.holistic_keypoints(pose, None, None, (480, 640, 3))  # H 480, W 640
    assert kp.shape == (MEDIAPIPE_HOLISTIC.num_keypoints, 3)
    np.testing.assert_array_equal(kp[:33], pose)


def test_missing_hands_have_zero_rows_and_no_boxes():
    kp = mpd.holistic_keypoints(_pose() * [400, 400, 1], None, None, (400, 400, 3))
    np.testing.assert_array_equal(kp[33:], 0.0)
    detection = detection_from_keypoints(kp, MEDIAPIPE_HOLISTIC, (400, 400, 3))
    assert detection is not None and detection.hand_boxes == (None, None)


def test_each_hand_takes_its_rows_and_outside_the_image_is_missing():
    """The hands as `hand_search` gave them: the left one's rows, the right one's; a hand's points
    farther than `IMAGE_MARGIN` outside the image have confidence 0."""
    shape = (300, 400, 3)
    left, right = _hand((0.72, 0.62)) * [400, 300], _hand((0.31, 0.58)) * [400, 300]
    kp = mpd.holistic_keypoints(_pose() * [400, 300, 1], left, right, shape)
    np.testing.assert_allclose(kp[LEFT_HAND, :2], left)
    np.testing.assert_allclose(kp[RIGHT_HAND, :2], right)
    np.testing.assert_array_equal(kp[33:, 2], 1.0)
    only_right = mpd.holistic_keypoints(_pose() * [400, 300, 1], None, right, shape)
    np.testing.assert_array_equal(only_right[LEFT_HAND], 0.0)
    detection = detection_from_keypoints(only_right, MEDIAPIPE_HOLISTIC, shape)
    assert detection.hand_boxes[0] is None and detection.hand_boxes[1] is not None
    beyond = right + [0.0, 300.0 * (1 + 2 * mpd.IMAGE_MARGIN) - right[0, 1]]  # the wrist well below the image
    kp = mpd.holistic_keypoints(_pose() * [400, 300, 1], None, beyond, shape)
    assert kp[54, 2] == 0.0 and kp[RIGHT_HAND, 2].max() == 1.0


def test_mapping_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(33, 3\)"):
        mpd.holistic_keypoints(np.zeros((32, 3)), None, None, (10, 10, 3))
    with pytest.raises(ValueError, match=r"\(21, 2\)"):
        mpd.holistic_keypoints(_pose(), np.zeros((21, 3)), None, (10, 10, 3))


def test_images_convert_to_bgr_uint8():
    rng = np.random.default_rng(1)
    bgr = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    assert mpd.as_bgr_uint8(bgr) is not None and np.array_equal(mpd.as_bgr_uint8(bgr), bgr)
    bgra = np.concatenate([bgr, np.full((4, 5, 1), 7, np.uint8)], axis=2)
    np.testing.assert_array_equal(mpd.as_bgr_uint8(bgra), bgr)
    gray = bgr[:, :, 0]
    np.testing.assert_array_equal(mpd.as_bgr_uint8(gray), np.repeat(gray[:, :, None], 3, axis=2))
    np.testing.assert_array_equal(mpd.as_bgr_uint8(gray[:, :, None]), mpd.as_bgr_uint8(gray))
    np.testing.assert_array_equal(mpd.as_bgr_uint8(bgr.astype(np.uint16) * 257), bgr)  # 16-bit: high byte
    for bad in (np.zeros((4, 5, 2), np.uint8), np.zeros((0, 5, 3), np.uint8), np.zeros((4, 5, 3, 1), np.uint8)):
        with pytest.raises(ValueError, match="shape"):
            mpd.as_bgr_uint8(bad)
    with pytest.raises(ValueError, match="dtype"):
        mpd.as_bgr_uint8(np.zeros((4, 5, 3), np.float64))


def test_region_from_alignment_points():
    """MediaPipe's rule: centred on the hip centre, 2.5 radii across, turned so the top is up."""
    roi = mpd.roi_from_points((100.0, 200.0), (100.0, 120.0))  # upright: the top above the hips
    assert roi == pytest.approx((100.0, 200.0, 2.5 * 80.0, 0.0))
    lying = mpd.roi_from_points((100.0, 200.0), (180.0, 200.0))  # the top to the image's right
    assert lying.size == pytest.approx(200.0) and lying.rotation == pytest.approx(np.pi / 2)
    upside_down = mpd.roi_from_points((0.0, 0.0), (0.0, 10.0))
    assert abs(upside_down.rotation) == pytest.approx(np.pi)


def test_search_windows_cover_the_image_at_two_scales():
    assert mpd.search_windows(512, 512) == [(0, 0, 512, 512)]  # small: the whole image only
    windows = mpd.search_windows(720, 1280)
    assert windows[0] == (0, 0, 1280, 720)
    squares = windows[1:]
    assert {x1 - x0 for x0, y0, x1, y1 in squares} == {640} and all(x1 - x0 == y1 - y0 for x0, y0, x1, y1 in squares)
    assert min(w[0] for w in squares) == 0 and max(w[2] for w in squares) == 1280
    assert min(w[1] for w in squares) == 0 and max(w[3] for w in squares) == 720
    portrait = mpd.search_windows(1080, 810)
    assert len(portrait) == 7 and {x1 - x0 for x0, _, x1, _ in portrait[1:]} == {540}


def test_pose_confidences_drop_invisible_and_outside_landmarks():
    pose = np.array([[50, 50, 0, 0.9], [50, 50, 0, 0.49], [-1, 50, 0, 0.9], [-10, 50, 0, 0.9],
                     [50, 103, 0, 0.8], [50, 110, 0, 0.8], [np.nan, 5, 0, 0.9]], np.float64)
    # 100 x 200 image (H 100): the margin is 2% of each side (4 px in x, 2 px in y).
    np.testing.assert_array_equal(mpd.pose_confidences(pose, (100, 200, 3)), [0.9, 0, 0.9, 0, 0, 0, 0])


def _face(x0, y0, side, score=0.9) -> ps.FaceBox:
    eyes = [(x0 + 0.3 * side, y0 + 0.4 * side), (x0 + 0.7 * side, y0 + 0.4 * side)]
    rest = [(x0 + 0.5 * side, y0 + 0.6 * side), (x0 + 0.5 * side, y0 + 0.8 * side), (x0, y0 + 0.5 * side),
            (x0 + side, y0 + 0.5 * side)]
    return ps.FaceBox(score, np.array([x0, y0, x0 + side, y0 + side], np.float64), np.array(eyes + rest))


def _face_points(x, y, spread=10.0) -> np.ndarray:
    """(11, 2) pose face points round a nose at (x, y)."""
    offsets = np.array([[0, 0], [-1, -1], [-2, -1], [-3, -1], [1, -1], [2, -1], [3, -1], [-4, 0], [4, 0],
                        [-1, 2], [1, 2]], np.float64)
    return np.array([x, y]) + spread * offsets / 4


def test_face_boxes_seen_in_several_windows_merge_into_the_most_confident():
    faces = [_face(100, 100, 50, 0.7), _face(102, 98, 52, 0.9), _face(300, 100, 50, 0.6), _face(120, 110, 50, 0.8)]
    merged = ps.merge_faces(faces)
    assert [f.score for f in merged] == [0.9, 0.6]  # 0.7 and 0.8 overlap the 0.9 box by more than 0.3
    assert ps.face_box_iou(faces[0].box, faces[2].box) == 0.0
    assert ps.face_box_iou(faces[0].box, faces[0].box) == pytest.approx(1.0)


def test_a_face_implies_a_body_region_below_it():
    face = _face(100, 100, 40)
    points, roi = ps.body_roi_from_face(face)
    hip, top = points
    np.testing.assert_allclose(hip, [120, 120 + ps.FACE_TO_HIP * 40])
    np.testing.assert_allclose(hip - top, [0, ps.FACE_TO_RADIUS * 40])
    assert roi == pytest.approx((120, 120 + ps.FACE_TO_HIP * 40, 2.5 * ps.FACE_TO_RADIUS * 40, 0.0))
    # MediaPipe's own region rule on those alignment points gives the same square.
    assert mpd.roi_from_points(hip, top) == pytest.approx(roi)
    compact = ps.body_roi_from_face(face, *ps.FACE_BODIES[1])[1]
    assert compact.size < roi.size and compact.cy < roi.cy


def test_faces_and_people_match_one_to_one_by_the_face_points_in_the_box():
    faces = [_face(100, 100, 50), _face(300, 100, 50)]
    inside, neck, other = _face_points(125, 130), _face_points(125, 190), _face_points(320, 125)
    assert ps.face_agrees(inside[ps.FACE_POINTS], faces[0].box)
    assert not ps.face_agrees(neck[ps.FACE_POINTS], faces[0].box)  # face landmarks on the neck: below the box
    assert ps.match_faces([p[ps.FACE_POINTS] for p in (inside, neck, other)], faces) == [0, None, 1]
    # Two readings of one face: the one nearer the box's centre takes it, the other none.
    assert ps.match_faces([_face_points(140, 140)[ps.FACE_POINTS], inside[ps.FACE_POINTS]], faces[:1]) == [None, 0]


def test_mask_support_is_the_mask_within_the_square_round_each_point():
    mask = np.zeros((100, 100), np.float32)
    mask[40:60, 40:60] = 1.0
    points = np.array([[50, 50], [65, 50], [75, 50], [-20, 50], [np.nan, 1]], np.float64)
    np.testing.assert_array_equal(ps.mask_support(mask, points, 6), [1, 1, 0, 0, 0])
    pose = np.zeros((33, 4))
    pose[:, :2], pose[:, 3] = (50, 50), 0.9
    pose[25:27, :2] = (50, 90)  # knees off the mask: unseen
    pose[27, 3] = 0.2  # an invisible ankle on the mask: unseen
    seen = mpd.seen_landmarks(pose, (100, 100, 3), mask, radius=100.0)
    assert seen.sum() == 30 and not seen[[25, 26, 27]].any()
    assert mpd.seen_landmarks(pose, (100, 100, 3), None, 100.0).sum() == 32  # no mask: visibility alone


def test_video_filter_follows_constant_motion_without_lag():
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 100, (33, 2))
    person = None
    for frame in range(12):
        pose = np.column_stack([base + [3.0 * frame, 0.0], np.zeros(33), np.full(33, 0.9)])
        new = mpd._Person(0.9, pose, np.zeros((33, 4)), np.array([[50.0 + 3 * frame, 80.0], [50.0 + 3 * frame, 20.0]]))
        person = new if person is None else mpd._smoothed(new, person)
    np.testing.assert_allclose(person.pose[:, :2], base + [33.0, 0.0], atol=0.5)
    flicker = mpd._smoothed(mpd._Person(0.9, np.column_stack([base, np.zeros(33), np.full(33, 0.3)]), np.zeros((33, 4)),
                                        np.zeros((2, 2))),
                            mpd._Person(0.9, np.column_stack([base, np.zeros(33), np.full(33, 0.9)]), np.zeros((33, 4)),
                                        np.zeros((2, 2))))
    assert np.all(flicker.pose[:, 3] > mpd.MIN_VISIBILITY)  # one low frame does not drop a landmark


def test_two_lanes_keep_the_order_and_give_each_lane_its_items_in_turn():
    """`MediaPipeGraphs.on_two_lanes`: even-numbered items on lane 0, odd ones on lane 1, each lane's in order (a
    lane's graph never runs two calls at once), the results in the items' order."""
    import concurrent.futures
    import threading

    det = object.__new__(mpg.MediaPipeGraphs)
    calls, lock = [], threading.Lock()

    def work(item, lane):
        with lock:
            calls.append((lane, item))
        return item * 10

    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as det._pool:
        assert det.on_two_lanes(work, [0, 1, 2, 3, 4]) == [0, 10, 20, 30, 40]
        assert [item for lane, item in calls if lane == 0] == [0, 2, 4]
        assert [item for lane, item in calls if lane == 1] == [1, 3]
        calls.clear()
        assert det.on_two_lanes(work, [7]) == [70] and calls == [(0, 7)]
        assert det.on_two_lanes(work, []) == []


def test_without_mediapipe_the_detector_is_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # makes `import mediapipe` fail
    with pytest.raises(FmocapError, match="`detect` extra") as info:
        mpd.MediaPipeDetector()
    assert "\n" not in str(info.value)


# --- the real models ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def detector():
    pytest.importorskip("mediapipe")
    with mpd.MediaPipeDetector(static_image_mode=True) as det:
        yield det


@pytest.fixture(scope="module")
def astronaut_bgr():
    from skimage import data

    return np.ascontiguousarray(data.astronaut()[:, :, ::-1])


def _assert_valid_box(box, image_shape):
    x, y, w, h = box
    assert w >= 1 and h >= 1 and x >= 0 and y >= 0
    assert x + w <= image_shape[1] + 1e-9 and y + h <= image_shape[0] + 1e-9


def _assert_inside(point, box):
    x, y, w, h = box
    assert x <= point[0] <= x + w and y <= point[1] <= y + h, (point, box)


def test_astronaut_face_and_shoulders(detector, astronaut_bgr):
    (person,) = detector(astronaut_bgr)
    kp = person.keypoints
    assert person.keypoint_set is MEDIAPIPE_HOLISTIC and kp.shape == (75, 3)
    nose, left_shoulder, right_shoulder = kp[0], kp[11], kp[12]
    # By eye: the face spans x 165..290, y 20..185, the nose tip near (222, 128); the shoulders
    # are at y ~ 240..300, the person's right on the image's left (she faces the camera).
    assert 195 <= nose[0] <= 250 and 105 <= nose[1] <= 150 and nose[2] > 0.9
    assert 250 <= left_shoulder[0] <= 370 and 200 <= left_shoulder[1] <= 320
    assert 50 <= right_shoulder[0] <= 170 and 200 <= right_shoulder[1] <= 320
    assert min(left_shoulder[2], right_shoulder[2]) > 0.9
    _assert_valid_box(person.body_box, astronaut_bgr.shape)
    for point in (nose, left_shoulder, right_shoulder):
        _assert_inside(point, person.body_box)
    assert person.hand_boxes == (None, None)  # her hands are out of view


def test_pixel_coordinates_follow_width_and_mirroring(detector, astronaut_bgr):
    nose = detector(astronaut_bgr)[0].keypoints[0, :2]
    wide = np.full((512, 768, 3), 200, np.uint8)  # grey margin on the right: W != H
    wide[:, :512] = astronaut_bgr
    np.testing.assert_allclose(detector(wide)[0].keypoints[0, :2], nose, atol=8.0)
    # The landmark model is not exactly mirror-symmetric: ~3 px from one pass, ~11 px after the
    # search's second pass (its region from the first pass's landmarks).
    mirrored = detector(np.ascontiguousarray(astronaut_bgr[:, ::-1]))[0].keypoints[0, :2]
    np.testing.assert_allclose(mirrored, [512 - nose[0], nose[1]], atol=14.0)


def test_counts_say_what_was_proposed_and_why_people_were_left_out(detector, astronaut_bgr):
    before = detector.counts
    detector(astronaut_bgr)
    after = detector.counts
    assert set(after) == {"proposed_pose_detector", "proposed_face_detector", "proposed_edge_region",
                          "proposed_followed", "confirmed", "rejected_no_landmarks", "rejected_duplicate",
                          "rejected_face_disagreement", "rejected_narrow_at_edge", "people_rejected", "hands_dropped",
                          *mpd.HAND_COUNTS.values()}
    gained = {key: after[key] - before[key] for key in after}
    assert gained["proposed_pose_detector"] >= 1 and gained["confirmed"] == 1
    proposed = sum(v for k, v in gained.items() if k.startswith("proposed_"))
    decided = sum(v for k, v in gained.items() if k == "confirmed" or k.startswith("rejected_"))
    assert proposed == decided  # every proposal ends confirmed or rejected for one reason


def test_blank_image_has_no_person(detector):
    assert detector(np.zeros((360, 480, 3), np.uint8)) == []
    assert detector(np.full((360, 480, 3), 255, np.uint8)) == []


def test_video_mode_tracks_a_still_person(astronaut_bgr):
    pytest.importorskip("mediapipe")
    with mpd.MediaPipeDetector(static_image_mode=False) as det:
        noses = np.array([det(astronaut_bgr)[0].keypoints[0, :2] for _ in range(3)])
    np.testing.assert_allclose(noses, noses[[0, 0, 0]], atol=8.0)  # tracking re-crops: a few px


def test_video_mode_finds_people_who_enter_and_lets_go_of_those_who_leave(astronaut_bgr):
    """Nobody followed: the search runs on every frame, so a person entering is found at once; a
    person leaving is lost (the search runs again and finds nobody)."""
    pytest.importorskip("mediapipe")
    blank = np.full_like(astronaut_bgr, 90)
    with mpd.MediaPipeDetector(static_image_mode=False, redetect_every=50) as det:
        counts = [len(det(frame)) for frame in (blank, blank, astronaut_bgr, astronaut_bgr, blank, astronaut_bgr)]
        assert counts == [0, 0, 1, 1, 0, 1]
        assert len(det(astronaut_bgr[:400])) == 1  # another frame size: the search again


def test_detector_rejects_other_images_and_refuses_after_close(astronaut_bgr):
    pytest.importorskip("mediapipe")
    det = mpd.MediaPipeDetector()
    with pytest.raises(ValueError, match="shape"):
        det(astronaut_bgr[:, :, :2])
    with pytest.raises(ValueError, match="dtype"):
        det(astronaut_bgr.astype(np.float32))
    det.close()
    det.close()  # closing again does nothing
    with pytest.raises(ValueError, match="closed"):
        det(astronaut_bgr)


def test_rendered_synthetic_body_is_found(detector, embedded_model_path):
    """Our embedded body, front view in a T-pose with a skin colour: MediaPipe finds the person
    (it may take the faceless front for a back and swap left and right, so sides are not checked)
    and any hand it finds sits at a pose wrist."""
    import jax

    from fmocap_jax.body import demo_poses

    from fmocap_jax.geometry import render
    from fmocap_jax.body.body_model import load_smplx, smplx_forward

    model = load_smplx(embedded_model_path)
    vertices = np.asarray(jax.jit(smplx_forward)(model, demo_poses.pose_params(model, "t_pose")).vertices)
    size = (512, 512)
    placed = render.orthographic_view(vertices, size=size)
    image, mask = render.render_mesh(placed, np.asarray(model.faces), image=np.full((*size, 3), 235, np.uint8),
                                     color=(0.55, 0.65, 0.85), return_mask=True)
    (person,) = detector(image)
    rows, cols = np.nonzero(mask)
    x0, y0, w, h = person.body_box
    inter_w = max(0.0, min(x0 + w, cols.max() + 1) - max(x0, cols.min()))
    inter_h = max(0.0, min(y0 + h, rows.max() + 1) - max(y0, rows.min()))
    mask_area = (cols.max() + 1 - cols.min()) * (rows.max() + 1 - rows.min())
    assert inter_w * inter_h / (w * h + mask_area - inter_w * inter_h) > 0.6
    nose = person.keypoints[0]
    head_rows = rows.min() + 0.15 * (rows.max() - rows.min())  # the head: top 15% of the body
    assert mask[int(nose[1]), int(nose[0])] and nose[1] < head_rows
    for side, box in enumerate(person.hand_boxes):
        if box is not None:
            _assert_valid_box(box, image.shape)
            wrist = person.keypoints[mpd.POSE_WRISTS[side], :2]
            hand_wrist = person.keypoints[33 + 21 * side, :2]
            assert np.linalg.norm(wrist - hand_wrist) < 0.05 * size[0]


def test_pipeline_runs_with_the_mediapipe_detector(tmp_path, embedded_model_path, capfd):
    """`run_pipeline(..., detector="mediapipe")` on the demo clip (copy-and-paste of simulated modules,
    so nothing compiles the fit): the person is found in most frames, its box covers the rendered
    silhouette, and the keypoints recorded are MediaPipe's. The process's stderr (file descriptor 2)
    holds none of the libraries' chatter (absl `W0000` lines, TFLite's notice) and no protobuf
    deprecation warning is raised, even with every warning shown."""
    pytest.importorskip("mediapipe")
    import warnings

    from fmocap_jax.body.body_model import load_smplx
    from fmocap_jax.pipeline.demo_clip import write_demo_clip
    from fmocap_jax.pipeline.run import RunOptions, run_pipeline
    from fmocap_jax.pipeline.simulated import SimulatedRegressors

    model = load_smplx(embedded_model_path)
    clip = write_demo_clip(tmp_path / "clip", model, num_frames=6, size=(240, 320))
    truth = clip.truth
    out = tmp_path / "out"
    capfd.readouterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_pipeline(clip.video, out, RunOptions(mode="copy-paste", detector="mediapipe", progress=False),
                     regressors=SimulatedRegressors(truth.params, truth.camera, truth.crop), model=model)
    err = capfd.readouterr().err
    for chatter in ("W0000", "TensorFlow Lite", "absl::InitializeLog"):
        assert chatter not in err, err
    assert not [w for w in caught if "GetPrototype" in str(w.message)]
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["keypoint_set"] == "mediapipe_holistic"
    found = [(i, f["people"][0]) for i, f in enumerate(summary["frames"]) if f["people"]]
    assert len(found) >= 5
    for i, person in found:
        rows, cols = np.nonzero(truth.silhouettes[i])
        x0, y0, w, h = person["bbox"]
        centre = np.array([x0 + w / 2, y0 + h / 2])
        assert abs(centre[0] - cols.mean()) < 0.15 * 320 and abs(centre[1] - rows.mean()) < 0.2 * 240
        assert person["reproj_px"] is not None and np.isfinite(person["reproj_px"])


# --- quiet: the libraries' chatter is dropped, errors and our own lines are kept -----------------


def test_native_noise_is_absl_info_and_warning_lines_and_two_notices():
    noise = [b"W0000 00:00:1797460461.563107    5851 inference_feedback_manager.cc:114] Feedback manager "
             b"requires a model with a single signature inference. Disabling support for feedback tensors.",
             b"I0000 00:00:1797460461.563107    5851 gl_context.cc:357] GL version: 2.1",
             b"W1216 22:53:01.123456  4242 landmark_projection_calculator.cc:186] Using NORM_RECT without "
             b"IMAGE_DIMENSIONS is only supported for the square ROI.",
             b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.",
             b"WARNING: All log messages before absl::InitializeLog() is called are written to STDERR"]
    kept = [b"E0000 00:00:1797460461.563107    5851 calculator_graph.cc:887] INTERNAL: graph failed",
            b"F0000 00:00:1797460461.563107    5851 check.cc:1] Check failed",
            b"fmocap: warning: frame 3 (a): skipped", b"Traceback (most recent call last):", b""]
    assert all(mpd.is_native_noise(line) for line in noise)
    assert not any(mpd.is_native_noise(line) for line in kept)


def test_quiet_native_stderr_drops_only_the_noise(capfd):
    with mpg.quiet_native_stderr():
        os.write(2, b"W0000 00:00:1.5    7 inference_feedback_manager.cc:114] Feedback manager requires ...\n")
        os.write(2, b"E0000 00:00:1.5    7 graph.cc:1] a real error\n")
        os.write(2, b"fmocap: warning: ours\n")
        print("fmocap: note: through sys.stderr", file=sys.stderr, flush=True)
    err = capfd.readouterr().err
    assert sorted(err.splitlines()) == ["E0000 00:00:1.5    7 graph.cc:1] a real error",
                                        "fmocap: note: through sys.stderr", "fmocap: warning: ours"]
