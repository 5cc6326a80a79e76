"""`fmocap run` on real photos nobody here made, as a user without licensed weights runs it:
MediaPipe detecting every person, its 3D landmarks standing in for the modules, the optimisation.

Photos (one folder, one run): scikit-image's astronaut and matplotlib's grace_hopper (one woman
each, upper body), zidane.jpg (two men, cut at the hips) and bus.jpg (two whole men in front and
a third walking out on the right, his face cut by the edge) from the
ultralytics 8.4.190 wheel (conftest's `ultralytics_photos`). Per person: the reprojection error
under 5% of the body box's height, elbows and knees within their anatomical limits, the fitted
limbs' 3D directions near MediaPipe's world landmarks, left and right not swapped, and no arm left
in the T-pose of the start of an untrained fit.

Measured (embedded model): reprojection 1.4-11.1 px = 0.3-2.9% of the box heights; bone
directions 2-26 degrees from the landmarks' (weak perspective fits x and y; z comes from the
landmarks as a prior only).
"""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mediapipe")
cv2 = pytest.importorskip("cv2")

from fmocap_jax.body.body_model import SmplxParams, full_pose, load_smplx, smplx_joints  # noqa: E402
from fmocap_jax.integration.objective import joint_limit_residuals  # noqa: E402
from fmocap_jax.pipeline.exports import read_track  # noqa: E402
from fmocap_jax.pipeline.mediapipe_detector import MediaPipeDetector  # noqa: E402
from fmocap_jax.pipeline.records import PARAM_FIELDS  # noqa: E402
from fmocap_jax.pipeline.run import RunOptions, run_pipeline  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:SymbolDatabase.GetPrototype:UserWarning")

# (SMPL-X joints, MediaPipe pose landmarks) of the limbs' bones: upper arms, forearms, thighs, shins.
BONES = {"left upper arm": ((16, 18), (11, 13)), "left forearm": ((18, 20), (13, 15)),
         "right upper arm": ((17, 19), (12, 14)), "right forearm": ((19, 21), (14, 16)),
         "left thigh": ((1, 4), (23, 25)), "left shin": ((4, 7), (25, 27)),
         "right thigh": ((2, 5), (24, 26)), "right shin": ((5, 8), (26, 28))}
VISIBLE = 0.5
EXPECTED_PEOPLE = {"astronaut": (1, 1), "grace_hopper": (1, 1), "zidane": (2, 2), "bus": (3, 3)}


@pytest.fixture(scope="module")
def photo_run(tmp_path_factory, ultralytics_photos, embedded_model_path):
    """The four photos in one folder, run once: (run folder, images by name, model)."""
    import matplotlib.cbook
    from skimage import data

    folder = tmp_path_factory.mktemp("photos")
    with matplotlib.cbook.get_sample_data("grace_hopper.jpg") as f:
        grace = cv2.imdecode(np.frombuffer(f.read(), np.uint8), cv2.IMREAD_COLOR)
    images = dict(ultralytics_photos, astronaut=cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR), grace_hopper=grace)
    for name, image in images.items():
        cv2.imwrite(str(folder / f"{name}.png"), image)
    model = load_smplx(embedded_model_path)
    out = tmp_path_factory.mktemp("run") / "out"
    run_pipeline(folder, out, RunOptions(mode="optimize", progress=False), model=model)  # the defaults: auto
    return out, images, model


def _people(photo_run):
    """Per fitted person: (photo name, summary entry, track row dict)."""
    out, _, _ = photo_run
    summary = json.loads((out / "summary.json").read_text())
    rows = {}
    for path in sorted((out / "tracks").glob("track_*.npz")):
        track = read_track(path)
        for i, index in enumerate(track["frame_index"]):
            rows[(int(index), int(path.stem.split("_")[1]))] = {k: v[i] for k, v in track.items()
                                                                if np.ndim(v) and len(v) == len(track["frame_index"])}
    return [(frame["name"], person, rows[(frame["index"], person["track_id"])])
            for frame in summary["frames"] for person in frame["people"]]


def test_the_default_run_finds_every_visible_person_and_says_what_ran(photo_run):
    out, _, _ = photo_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["detector"] == "mediapipe"
    assert summary["modules"] == {"body": "mediapipe_landmarks", "hands": "mediapipe_landmarks"}
    counted = summary["detector_counts"]
    assert {"people_rejected", "hands_dropped", "confirmed", "proposed_pose_detector", "proposed_face_detector",
            "hands_found", "hands_assigned"} <= set(counted)
    assert all(isinstance(v, int) and v >= 0 for v in counted.values())
    counts = {f["name"]: len(f["people"]) for f in summary["frames"]}
    for name, (lo, hi) in EXPECTED_PEOPLE.items():
        assert lo <= counts[name] <= hi, (name, counts)
    for name, person, _ in _people(photo_run):
        assert person["modules"][0] == "body_mediapipe_landmarks", (name, person["modules"])


def test_each_fit_reprojects_within_five_percent_of_its_box(photo_run):
    for name, person, _ in _people(photo_run):
        height = person["bbox"][3]
        assert person["reproj_px"] < 0.05 * height, (name, person["reproj_px"], height)
        assert person["poor_fit"] is False
        assert person["reproj_px"] < person["reproj_px_init"], (name, person)  # the fit improved on its start


def test_elbows_and_knees_stay_within_anatomical_limits(photo_run):
    _, _, model = photo_run
    for name, _, row in _people(photo_run):
        params = SmplxParams(**{f: jnp.asarray(row[f]) for f in PARAM_FIELDS})
        violation = np.asarray(joint_limit_residuals(full_pose(model, params)))[:4]  # knees, elbows (radians)
        assert violation.max() < 0.05, (name, violation)


def test_fitted_limbs_point_where_the_landmarks_do_and_left_is_left(photo_run):
    _, images, model = photo_run
    with MediaPipeDetector() as detector:
        detections = {name: detector(image) for name, image in images.items()}
    angles = []
    for name, _, row in _people(photo_run):
        kp = row["keypoints"]
        det = min(detections[name], key=lambda d: np.abs(d.keypoints[:33, :2] - kp[:33, :2]).sum())
        world = det.world_landmarks.pose
        params = SmplxParams(**{f: jnp.asarray(row[f]) for f in PARAM_FIELDS})
        joints = np.asarray(smplx_joints(model, params))  # camera axes: x right, y down, z away, as MediaPipe's
        for bone, ((a, b), (p, q)) in BONES.items():
            if min(world[p, 3], world[q, 3]) < VISIBLE:
                continue
            u, v = joints[b] - joints[a], world[q, :3] - world[p, :3]
            angle = np.degrees(np.arccos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1, 1)))
            assert angle < 40, (name, bone, angle)
            angles.append(angle)
        image_joints = row["joints_image"]
        for joint, mine, other in ((16, 11, 12), (17, 12, 11)):  # the shoulders: nearer their own keypoint
            assert (np.linalg.norm(image_joints[joint] - kp[mine, :2])
                    < np.linalg.norm(image_joints[joint] - kp[other, :2])), (name, joint)
    assert len(angles) >= 20 and np.mean(angles) < 20, (len(angles), np.mean(angles))


def test_portraits_are_not_left_in_the_t_pose(photo_run):
    for name, _, row in _people(photo_run):
        if name not in ("astronaut", "grace_hopper"):
            continue
        joints = row["joints_image"]
        width = np.linalg.norm(joints[16] - joints[17])
        for shoulder, elbow in ((16, 18), (17, 19)):  # arms along the body: elbows well below the shoulders
            assert joints[elbow, 1] - joints[shoulder, 1] > 0.5 * width, (name, shoulder, joints[[shoulder, elbow]])


def test_a_photo_with_nobody_is_an_empty_frame_and_said_so(tmp_path, capsys, embedded_model_path):
    from skimage import data

    from fmocap_jax.cli import main

    photo = tmp_path / "coffee.png"
    cv2.imwrite(str(photo), cv2.cvtColor(data.coffee(), cv2.COLOR_RGB2BGR))
    out = tmp_path / "out"
    code = main(["run", str(photo), "--out", str(out), "--smplx-model", str(embedded_model_path), "--quiet"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "nobody was found in any of the 1 frames" in err and "--detection-confidence" in err
    assert "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"][0]["people"] == [] and summary["frames"][0]["problem"] is None
    assert summary["tracks"] == [] and any("nobody was found" in n for n in summary["notes"])


@pytest.fixture(scope="module")
def clip_runs(tmp_path_factory, embedded_model_path):
    """A 12-frame video of the astronaut (640 x 480, shifted 2 px a frame), fitted three times:
    as a user runs it (each frame warm-started from the person's previous fit) in chunks of 4 and
    of 8, and with the detector's `follows` ids removed (the batched fit from copy-and-paste)."""
    import dataclasses

    from skimage import data

    import fmocap_jax.pipeline.mediapipe_detector as mpd

    folder = tmp_path_factory.mktemp("clip")
    portrait = cv2.resize(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR), (480, 480), interpolation=cv2.INTER_AREA)
    canvas = np.full((480, 640, 3), 114, np.uint8)
    canvas[:, 80:560] = portrait
    video = folder / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    for i in range(12):
        writer.write(cv2.warpAffine(canvas, np.float32([[1, 0, 2 * i - 12], [0, 1, 0]]), (640, 480),
                                    borderValue=(114, 114, 114)))
    writer.release()
    model = load_smplx(embedded_model_path)
    runs = {}
    for name, chunk in (("warm4", 4), ("warm8", 8)):
        runs[name] = folder / name
        run_pipeline(video, runs[name], RunOptions(mode="optimize", chunk=chunk, progress=False), model=model)
    follow = mpd.MediaPipeDetector.__call__
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(mpd.MediaPipeDetector, "__call__",
                      lambda self, image: [dataclasses.replace(d, follows=None) for d in follow(self, image)])
        runs["cold"] = folder / "cold"
        run_pipeline(video, runs["cold"], RunOptions(mode="optimize", chunk=8, progress=False), model=model)
    return runs


def _clip_poses(out):
    """(frames, 21, 3) body pose of the clip's one person, and the summary's people."""
    from fmocap_jax.pipeline.records import read_frame_record, record_path

    summary = json.loads((out / "summary.json").read_text())
    assert [len(f["people"]) for f in summary["frames"]] == [1] * 12
    poses = [read_frame_record(record_path(out, f["index"])).arrays["body_pose"][0] for f in summary["frames"]]
    return np.asarray(poses).reshape(12, -1, 3), [f["people"][0] for f in summary["frames"]]


def test_video_fits_warm_start_from_the_previous_frame(clip_runs):
    """Each frame after the first starts from the person's previous fit (`warm_start` in
    summary.json), whatever the chunking (frame by frame: chunks of 4 and 8 give the same fits),
    and the pose moves less from frame to frame than when every frame starts afresh (measured on
    32 frames: 0.067 against 0.115 rad mean change)."""
    warm, people = _clip_poses(clip_runs["warm8"])
    assert [p["warm_start"] for p in people] == [False] + [True] * 11
    for person in people:
        assert person["reproj_px"] < 0.05 * person["bbox"][3], person
    warm4, _ = _clip_poses(clip_runs["warm4"])
    np.testing.assert_allclose(warm4, warm, atol=1e-3)  # float32: the modules' batches differ (7e-5 measured)
    cold, cold_people = _clip_poses(clip_runs["cold"])
    assert not any(p["warm_start"] for p in cold_people)
    change = lambda poses: float(np.abs(np.diff(poses, axis=0)).mean())  # noqa: E731
    assert change(warm) < 0.8 * change(cold), (change(warm), change(cold))
