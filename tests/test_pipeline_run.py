"""`fmocap run` / `run_pipeline`: resume, folders, several people, exports, rendering, bad input.

The tests read conftest's shared demo clip (8 frames, 240 x 320) and its shared runs (`untrained_run`:
fitted, exported and rendered; `network_run`: both networks, copy-and-paste); every fitting run uses
the same fit configuration, so the Levenberg-Marquardt program compiles once per process (~30 s),
and a test that needs other outputs of the same frames resumes a copy of a shared run's records.
The end-to-end accuracy of the whole demo is in `test_cli.py::test_demo_end_to_end_accuracy_and_outputs`.
"""

from __future__ import annotations

import json
import pickle
import shutil
import signal
import struct
import subprocess
import sys
import threading

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax import load_smplx, smplx_joints
from fmocap_jax.body import skeleton
from fmocap_jax.body.body_model import SmplxParams
from fmocap_jax.body.bvh import bvh_joint_positions, read_bvh
from fmocap_jax.geometry.camera import CropInfo, body_camera_for_crop, body_camera_to_image
from fmocap_jax.cli import main
from fmocap_jax.integration.keypoints import OPENPOSE_BODY25_HANDS
from fmocap_jax.pipeline.exports import read_track
from fmocap_jax.pipeline.modules import NetworkRegressors, _rest_keypoints, mean_body_prediction
from fmocap_jax.pipeline.openpose import write_openpose_frame
from fmocap_jax.pipeline.records import PARAM_FIELDS
from fmocap_jax.pipeline.run import RunOptions, run_pipeline
from fmocap_jax.pipeline.sources import open_source
from helpers import DEMO_CLIP_FRAMES, UNTRAINED_RUN_OUTPUTS, one_line_error, pipeline_options

NUM_FRAMES = DEMO_CLIP_FRAMES


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


def _run(model, clip, out, **kw):
    return run_pipeline(clip.video, out, pipeline_options(clip, **kw), regressors=NetworkRegressors(model), model=model)


def _without_timings(summary: dict) -> dict:
    for frame in summary["frames"]:
        frame.pop("timings_s")
    return summary


class _Interrupt:
    """Untrained modules that stop the run (as Ctrl-C would) when asked for frame `stop_at`."""

    def __init__(self, model, stop_at: int):
        self.inner, self.stop_at = NetworkRegressors(model), stop_at
        self.body_trained = self.hand_trained = False

    def predict(self, frames):
        if any(frame.index >= self.stop_at for frame, _ in frames):
            raise KeyboardInterrupt
        return self.inner.predict(frames)


def test_resume_after_an_interruption_gives_the_uninterrupted_outputs(model, demo_clip, untrained_run, tmp_path):
    reference, _ = untrained_run
    out = tmp_path / "out"
    options = pipeline_options(demo_clip, **UNTRAINED_RUN_OUTPUTS)
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(demo_clip.video, out, options, regressors=_Interrupt(model, stop_at=5), model=model)
    done = sorted(p.name for p in (out / "frames").glob("*.npz"))
    assert done == [f"{i:06d}.npz" for i in range(4)], "the finished chunks are kept, the stopped one is not"
    assert not (out / "summary.json").exists()

    with pytest.raises(Exception, match="--resume"):  # a second run without --resume refuses the folder
        run_pipeline(demo_clip.video, out, options, regressors=NetworkRegressors(model), model=model)
    options = pipeline_options(demo_clip, **UNTRAINED_RUN_OUTPUTS, resume=True)
    report = run_pipeline(demo_clip.video, out, options, regressors=NetworkRegressors(model), model=model)
    assert report.frames_resumed == 4 and report.num_frames == NUM_FRAMES

    a, b = read_track(reference / "tracks" / "track_000.npz"), read_track(out / "tracks" / "track_000.npz")
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert (_without_timings(json.loads((reference / "summary.json").read_text()))
            == _without_timings(json.loads((out / "summary.json").read_text())))
    assert (reference / "tracks" / "track_000.bvh").read_text() == (out / "tracks" / "track_000.bvh").read_text()
    for name in ("mocap/clip_000000000006.jpg", "render/000006.png"):
        assert (reference / name).read_bytes() == (out / name).read_bytes(), name
    pickles = []
    for folder in (reference, out):
        with open(folder / "mocap" / "clip_000000000006_prediction_result.pkl", "rb") as f:
            data = pickle.load(f)
        assert data.pop("image_path") == str(folder / "mocap" / "clip_000000000006.jpg")  # each run's own frame
        pickles.append(pickle.dumps(data))
    assert pickles[0] == pickles[1]


def test_smoothing_keeps_the_track_near_its_frames(model, demo_clip, untrained_run, tmp_path):
    """Smoothed rotations stay near the raw ones (the untrained fits' orientation jumps by up to
    ~30 degrees between frames here): in particular the global orientation, a half turn about x
    whose rotation vector flips sign between frames (averaged per component it would be ~180 off).
    The smoothed run resumes the unsmoothed one's records (`--smooth` acts on the tracks only, so a
    resumed run may add it), so nothing is fitted again."""
    from fmocap_jax.geometry.rotation import axis_angle_to_matrix

    out = tmp_path / "out"
    shutil.copytree(untrained_run[0], out, ignore=shutil.ignore_patterns("tracks", "summary.json", "render", "meshes",
                                                                         "mocap"))
    report = _run(model, demo_clip, out, smooth=True, resume=True)
    assert report.frames_resumed == NUM_FRAMES
    raw = read_track(untrained_run[0] / "tracks" / "track_000.npz")
    smooth = read_track(out / "tracks" / "track_000.npz")
    assert bool(smooth["smoothed"]) and not bool(raw["smoothed"])
    for field in ("global_orient", "body_pose"):
        a = jax.vmap(axis_angle_to_matrix)(jnp.asarray(raw[field]).reshape(-1, 3))
        b = jax.vmap(axis_angle_to_matrix)(jnp.asarray(smooth[field]).reshape(-1, 3))
        cos = (jnp.trace(jnp.swapaxes(a, 1, 2) @ b, axis1=1, axis2=2) - 1.0) / 2.0
        degrees = np.degrees(np.arccos(np.clip(np.asarray(cos), -1.0, 1.0)))
        assert degrees.max() < 60.0 and degrees.mean() < 20.0, (field, degrees.max(), degrees.mean())
    assert not np.array_equal(raw["body_pose"], smooth["body_pose"])


def test_resume_with_other_options_is_refused(model, demo_clip, untrained_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(untrained_run[0], out)
    with pytest.raises(Exception, match="other options"):
        run_pipeline(demo_clip.video, out, pipeline_options(demo_clip, resume=True, hand_pose_dims=3),
                     regressors=NetworkRegressors(model), model=model)


def test_summary_records_every_frame_and_the_fit(untrained_run, demo_clip):
    out, report = untrained_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["num_frames"] == NUM_FRAMES == len(summary["frames"]) == report.num_frames
    assert summary["mode"] == "optimize" and any("untrained" in note for note in summary["notes"])
    for frame in summary["frames"]:
        (person,) = frame["people"]
        x, y, w, h = person["bbox"]
        assert w > 0 and h > 0 and person["track_id"] == 0
        assert "body_mean_pose" in person["modules"] and "optimization" in person["modules"]
        assert person["reproj_px"] < person["reproj_px_init"]
        seen = int((demo_clip.detections[frame["index"], :, 2] > 0).sum())
        assert (person["keypoints_seen"], person["keypoints_total"]) == (seen, 67) and person["found_by"] == {}
        assert set(frame["timings_s"]) == {"decode", "detect", "regress", "integrate", "write"}
        assert frame["timings_s"]["write"] > 0
    assert set(report.seconds) == {"decode", "detect", "regress", "integrate", "write"}
    assert set(report.output_seconds) == {"export", "render"} and report.problems == []
    assert summary["render"] == {"kind": "png", "path": "render", "frames": NUM_FRAMES, "problem": None}
    assert summary["source"] == {"kind": "video", "frames_expected": NUM_FRAMES, "frames_decoded": NUM_FRAMES}
    track = read_track(out / "tracks" / "track_000.npz")
    np.testing.assert_array_equal(track["frame_index"], np.arange(NUM_FRAMES))
    assert track["joints_image"].shape == (NUM_FRAMES, 127, 2)
    np.testing.assert_array_equal(track["seen"], demo_clip.detections[:, :, 2] > 0)  # (T, K) bool
    assert np.isfinite(track["reproj_px"]).all()
    # The recorded error is the fitted track's: recompute it from the track's joints and the detections.
    detected = demo_clip.detections[:, :, :2]
    ids = OPENPOSE_BODY25_HANDS.model_joint_ids
    used = OPENPOSE_BODY25_HANDS.weight_array > 0
    errors = np.linalg.norm(track["joints_image"][:, ids] - detected, axis=-1)[:, used].mean(axis=1)
    np.testing.assert_allclose(errors, track["reproj_px"], rtol=1e-3, atol=1e-3)


def test_bvh_holds_the_tracks_skeleton_motion(model, untrained_run):
    out, _ = untrained_run
    track = read_track(out / "tracks" / "track_000.npz")
    motion = read_bvh(out / "tracks" / "track_000.bvh")
    assert motion.motion.shape[0] == NUM_FRAMES
    positions = bvh_joint_positions(motion) / 100.0  # centimetres -> metres
    order = [motion.joint_names.index(name) for name in skeleton.JOINT_NAMES]
    # The BVH stands upright (y up): its joints are the model's joints turned a half turn about x
    # from the image frame, with the root moving as the pelvis moves in the image. Its one skeleton
    # has the track's mean shape (each frame's fit has its own betas).
    shape = {f: np.broadcast_to(track[f].mean(0), track[f].shape) for f in ("betas", "expression")}
    params = SmplxParams(*(jnp.asarray(shape.get(f, track[f])) for f in PARAM_FIELDS))
    joints = np.asarray(jax.vmap(smplx_joints, in_axes=(None, 0))(model, params))[:, :55]
    relative = (joints - joints[:, :1]) * np.array([1.0, -1.0, -1.0])
    bvh = positions[:, order]
    np.testing.assert_allclose(bvh - bvh[:, :1], relative, atol=2e-5)
    pelvis_px = track["joints_image"][:, 0]
    ppm = 0.5 * (224.0 / track["crop_scale"][0]) * track["camera"][0, 0]
    np.testing.assert_allclose(bvh[:, 0, 0] - bvh[0, 0, 0], (pelvis_px[:, 0] - pelvis_px[0, 0]) / ppm, atol=1e-4)
    np.testing.assert_allclose(bvh[:, 0, 1] - bvh[0, 0, 1], -(pelvis_px[:, 1] - pelvis_px[0, 1]) / ppm, atol=1e-4)


def test_frankmocap_pickles_of_an_untrained_run(untrained_run):
    """Without weights no network ran: the hand networks' keys are None (as FrankMocap writes for a
    missing hand), the body's wrists are the fitted body's. (Every key against FrankMocap's:
    `test_frankmocap_pkl.py`.)"""
    out, _ = untrained_run
    with open(out / "mocap" / "clip_000000000003_prediction_result.pkl", "rb") as f:
        data = pickle.load(f)
    assert data["smpl_type"] == "smplx" and data["demo_type"] == "frank"
    assert data["image_path"] == str(out / "mocap" / "clip_000000000003.jpg")
    assert len(data["body_bbox_list"]) == len(data["hand_bbox_list"]) == len(data["pred_output_list"]) == 1
    person = data["pred_output_list"][0]
    assert person["pred_body_pose"].shape == (1, 72) and person["pred_betas"].shape == (1, 10)
    assert person["pred_left_hand_pose"].shape == person["pred_right_hand_pose"].shape == (1, 45)
    assert person["pred_body_joints_img"].shape == (49, 3)
    assert person["pred_lhand_joints_img"].shape == person["pred_rhand_joints_img"].shape == (21, 3)
    np.testing.assert_array_equal(person["pred_body_pose"][0, 66:], 0.0)  # no body network: no palms
    for side in ("left", "right"):
        wrist = person["pred_body_pose"][0, 3 * (20 if side == "left" else 21):][:3]
        np.testing.assert_array_equal(person[f"{side}_hand_local_orient_body"][0], wrist)
        assert person[f"{side}_hand_global_orient_body"].shape == (1, 3)
        for key in ("{}_hand_local_orient_hand", "{}_hand_global_orient_hand", "pred_{}_hand_betas", "{}_hand_camera",
                    "{}_hand_bbox_scale_ratio", "{}_hand_bbox_top_left"):
            assert person[key.format(side)] is None, key
    assert set(data["hand_bbox_list"][0]) == {"left_hand", "right_hand"}


def test_render_draws_the_mesh_where_it_projects(model, untrained_run, demo_clip):
    out, _ = untrained_run
    frames = list(open_source(demo_clip.video).frames())
    pictures = sorted((out / "render").glob("*.png"))
    assert len(pictures) == NUM_FRAMES
    track = read_track(out / "tracks" / "track_000.npz")
    i = 5
    picture = cv2.imread(str(pictures[i]))
    assert picture.shape == (240, 640, 3)  # the frame and the side view
    params = SmplxParams(*(jnp.asarray(track[f][i]) for f in PARAM_FIELDS))
    from fmocap_jax import smplx_forward
    from fmocap_jax.geometry.render import render_mesh

    crop = CropInfo(jnp.asarray(track["crop_scale"][i]), jnp.asarray(track["crop_top_left"][i]))
    vertices = np.asarray(body_camera_to_image(smplx_forward(model, params).vertices, jnp.asarray(track["camera"][i]), crop))
    _, mask = render_mesh(vertices, np.asarray(model.faces), size=(240, 320), return_mask=True)
    changed = (picture[:, :320].astype(int) - frames[i].image.astype(int)).any(axis=2)
    assert mask.sum() > 1000
    assert changed[mask].mean() > 0.95 and not changed[~mask].any()
    assert (picture[:, 320:] != picture[0, 320]).any(axis=2).sum() > 500  # the side view shows the person


def test_render_keypoints_marks_the_detections_and_the_fit(model, untrained_run, demo_clip, tmp_path):
    """`render_keypoints`: the same render (resumed from the full run's records, so no fitting) with
    each frame's detected keypoints and fitted joints drawn over it: only near those, never on the
    side view."""
    from fmocap_jax.pipeline.overlay import KEYPOINT_COLORS

    reference, _ = untrained_run
    out = tmp_path / "out"
    shutil.copytree(reference, out, ignore=shutil.ignore_patterns("render", "meshes", "mocap"))
    options = pipeline_options(demo_clip, render="png", render_keypoints=True, resume=True)
    report = run_pipeline(demo_clip.video, out, options, regressors=NetworkRegressors(model), model=model)
    assert report.frames_resumed == NUM_FRAMES and report.problems == []
    i = 5
    plain = cv2.imread(str(reference / "render" / f"{i:06d}.png")).astype(int)
    marked = cv2.imread(str(out / "render" / f"{i:06d}.png")).astype(int)
    assert marked.shape == plain.shape == (240, 640, 3)
    np.testing.assert_array_equal(marked[:, 320:], plain[:, 320:])  # the side view is untouched
    track = read_track(out / "tracks" / "track_000.npz")
    keypoints = track["keypoints"][i]
    confident = keypoints[:, 2] >= 0.1
    assert confident.sum() > 20
    changed = (marked[:, :320] != plain[:, :320]).any(axis=2)
    rows, cols = np.mgrid[:240, :320]
    kset = OPENPOSE_BODY25_HANDS
    fitted = track["joints_image"][i][kset.model_joint_ids[confident & (kset.weight_array > 0)]]
    marks = np.concatenate([keypoints[confident, :2], fitted])
    near = np.zeros_like(changed)
    for x, y in marks:
        near |= np.hypot(cols + 0.5 - x, rows + 0.5 - y) < 8
    segments = np.zeros_like(changed, np.uint8)  # bones and residuals run between marks
    for a, b in ((a, b) for a in keypoints[confident, :2] for b in marks):
        cv2.line(segments, tuple(np.floor(a).astype(int)), tuple(np.floor(b).astype(int)), 1, 5)
    assert changed.sum() > 200 and not changed[~(near | segments.astype(bool))].any()
    colours = set(map(tuple, marked[:, :320].reshape(-1, 3)))
    for side in ("left", "right"):  # both sides' dots are there
        assert tuple(KEYPOINT_COLORS[("body", side)]) in colours


def test_folder_input_skips_non_images_and_links_several_people(model, demo_clip, tmp_path):
    images, keypoints = tmp_path / "images", tmp_path / "keypoints"
    images.mkdir()
    keypoints.mkdir()
    frames = list(open_source(demo_clip.video).frames())[:4]
    for frame in frames:
        cv2.imwrite(str(images / f"img{frame.index}.png"), frame.image)
    (images / "img1_notes.txt").write_text("not an image")
    people = demo_clip.detections[:4].copy()
    write_openpose_frame(keypoints / "img0_keypoints.json", [people[0]])
    write_openpose_frame(keypoints / "img1_keypoints.json", [])  # nobody in this frame
    small = people[2].copy()
    small[:, :2] = (small[:, :2] - small[:, :2].mean(0)) * 0.5 + np.array([60.0, 120.0])
    write_openpose_frame(keypoints / "img2_keypoints.json", [small, people[2]])
    write_openpose_frame(keypoints / "img3_keypoints.json", [people[3], small + np.array([1.0, 0.0, 0.0])])
    out = tmp_path / "out"
    with pytest.warns(UserWarning) as caught:
        run_pipeline(images, out, RunOptions(mode="optimize", keypoints=keypoints, chunk=2, progress=False),
                     regressors=NetworkRegressors(model), model=model)
    assert any("img1_notes" in str(w.message) for w in caught)
    summary = json.loads((out / "summary.json").read_text())
    by_name = {f["name"]: f for f in summary["frames"]}
    assert set(by_name) == {"img0", "img1", "img1_notes", "img2", "img3"}
    assert by_name["img1"]["people"] == [] and by_name["img1"]["problem"] is None
    assert by_name["img1_notes"]["problem"].startswith("skipped") and by_name["img1_notes"]["people"] == []
    # Largest first in each frame; the big person keeps track 0 across the empty frame, the small one is track 1.
    assert [p["track_id"] for p in by_name["img2"]["people"]] == [0, 1]
    assert [p["track_id"] for p in by_name["img3"]["people"]] == [0, 1]
    assert [t["num_frames"] for t in summary["tracks"]] == [3, 2]
    assert read_track(out / "tracks" / "track_001.npz")["frame_name"].tolist() == ["img2", "img3"]


# --------------------------------------------------------------------------------------------------
# Pieces
# --------------------------------------------------------------------------------------------------


def test_mean_body_camera_recovers_a_known_scale_and_translation(model):
    """Keypoints imaged from the upright rest pose with a known camera give that camera back."""
    crop = CropInfo(np.asarray(224.0 / 400.0), np.asarray([100.0, 50.0]))
    camera = np.array([0.8, 0.05, -0.1])
    ids = tuple(OPENPOSE_BODY25_HANDS.model_joint_ids.tolist())
    points = np.asarray(_rest_keypoints(model, ids), np.float64) * np.array([1.0, -1.0, -1.0])
    image = np.asarray(body_camera_to_image(jnp.asarray(points), jnp.asarray(camera), crop))[:, :2]
    keypoints = np.concatenate([image, np.ones((len(ids), 1))], axis=1)
    keypoints[OPENPOSE_BODY25_HANDS.part_mask("left_hand"), :2] += 80.0  # arms and hands are ignored
    prediction = mean_body_prediction(model, keypoints, OPENPOSE_BODY25_HANDS, crop)
    np.testing.assert_allclose(prediction.camera, camera, atol=1e-4)
    np.testing.assert_allclose(prediction.rotmats[0], np.diag([1.0, -1.0, -1.0]))


def test_body_camera_for_crop_images_points_identically():
    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.normal(size=(20, 3)))
    camera = jnp.asarray([0.9, 0.1, -0.2])
    a = CropInfo(jnp.asarray(224.0 / 300.0), jnp.asarray([40.0, 10.0]))
    b = CropInfo(jnp.asarray(224.0 / 420.0), jnp.asarray([-20.0, 75.0]))
    moved = body_camera_for_crop(camera, a, b)
    np.testing.assert_allclose(body_camera_to_image(points, moved, b)[:, :2], body_camera_to_image(points, camera, a)[:, :2],
                               atol=1e-9)


def test_video_source_streams_frames_with_openpose_names(demo_clip):
    source = open_source(demo_clip.video)
    assert source.kind == "video" and source.num_frames == NUM_FRAMES and source.fps == pytest.approx(24.0)
    frames = list(source.frames(start=5))
    assert [f.index for f in frames] == [5, 6, 7] and frames[0].name == "clip_000000000005"
    assert frames[0].image.shape == (240, 320, 3)


# --------------------------------------------------------------------------------------------------
# The command line on bad input: exit code 2 and one line naming the file
# --------------------------------------------------------------------------------------------------


def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys, demo_clip, embedded_model_path):
    out = str(tmp_path / "out")
    kp = str(demo_clip.keypoints_dir)
    video = str(demo_clip.video)
    one_line_error(capsys, ["run", str(tmp_path / "missing.mp4"), "--keypoints", kp, "--out", out], "missing.mp4")
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\x00\x01 not a video" * 100)
    one_line_error(capsys, ["run", str(broken), "--keypoints", kp, "--out", out], "broken.mp4")
    bad_image = tmp_path / "bad.png"
    bad_image.write_bytes(b"\x89PNG truncated")
    one_line_error(capsys, ["run", str(bad_image), "--keypoints", kp, "--out", out], "bad.png")
    empty = tmp_path / "empty"
    empty.mkdir()
    one_line_error(capsys, ["run", str(empty), "--keypoints", kp, "--out", out], "empty")
    one_line_error(capsys, ["run", video, "--keypoints", str(tmp_path / "nokp"), "--out", out], "nokp")
    one_line_error(capsys, ["run", video, "--detector", "openpose", "--out", out], "--keypoints")
    one_line_error(capsys, ["run", video, "--detector", "none", "--out", out], "--body-checkpoint")
    garbage = tmp_path / "body.pt"
    garbage.write_bytes(b"garbage")
    one_line_error(capsys, ["run", video, "--keypoints", kp, "--body-checkpoint", str(garbage), "--out", out,
                            "--smplx-model", str(embedded_model_path)], "body.pt")
    bad_model = tmp_path / "model.npz"
    bad_model.write_bytes(b"PK\x03\x04 not a zip")
    one_line_error(capsys, ["run", video, "--keypoints", kp, "--smplx-model", str(bad_model), "--out", out], "model.npz")
    one_line_error(capsys, ["run", video, "--keypoints", kp, "--export", "fbx", "--out", out], "fbx")


def test_without_mediapipe_the_default_detector_is_a_one_line_error_naming_the_options(tmp_path, capsys, demo_clip,
                                                                                        monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # makes `import mediapipe` fail
    one_line_error(capsys, ["run", str(demo_clip.video), "--detector", "mediapipe", "--out", str(tmp_path / "o")],
                   "mediapipe")
    err = one_line_error(capsys, ["run", str(demo_clip.video), "--out", str(tmp_path / "o2")], "--keypoints")
    assert "MediaPipe" in err and "--detector none" in err
    assert not (tmp_path / "o2" / "frames").exists()


def test_a_corrupt_keypoint_file_skips_its_frame_only(model, demo_clip, tmp_path):
    kp = tmp_path / "kp"
    shutil.copytree(demo_clip.keypoints_dir, kp)
    victim = sorted(kp.iterdir())[3]
    victim.write_text("{ not json")
    out = tmp_path / "out"
    with pytest.warns(UserWarning, match=victim.name):
        run_pipeline(demo_clip.video, out, pipeline_options(demo_clip, keypoints=kp), regressors=NetworkRegressors(model),
                     model=model)
    frames = json.loads((out / "summary.json").read_text())["frames"]
    assert victim.name in frames[3]["problem"] and frames[3]["people"] == []
    assert all(len(f["people"]) == 1 for i, f in enumerate(frames) if i != 3)
    assert read_track(out / "tracks" / "track_000.npz")["frame_index"].tolist() == [0, 1, 2, 4, 5, 6, 7]


@pytest.mark.parametrize("detector", ["openpose", "none"])
def test_copy_paste_with_networks(request, tmp_path, capsys, demo_clip, network_files, embedded_model_path, detector):
    """Both networks run (copy-and-paste, no fit). With OpenPose keypoints the hand boxes are the
    keypoints' and the reprojection error is recorded; with `--detector none` (the whole image is
    the body box) the hand boxes come from the body module's hand joints (the paper's online mode,
    `--fast-hand-boxes`) and there is no reprojection error. The OpenPose run is conftest's
    `network_run` (the same command, with `--export pkl`)."""
    if detector == "openpose":
        out, _ = request.getfixturevalue("network_run")
    else:
        body, hand = network_files
        out = tmp_path / "out"
        argv = ["run", str(demo_clip.video), "--out", str(out), "--mode", "copy-paste", "--detector", "none",
                "--body-checkpoint", str(body), "--hand-checkpoint", str(hand),
                "--smplx-model", str(embedded_model_path), "--quiet", "--chunk", "4", "--fast-hand-boxes"]
        assert main(argv) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "copy-paste" and summary["notes"] == []
    for frame in summary["frames"]:
        (person,) = frame["people"]
        fast = ["fast_hand_boxes"] if detector == "none" else []
        assert person["modules"][:1 + len(fast)] == ["body_regressor", *fast]
        assert person["modules"][-1] == "copy_and_paste"
        for side in ("left", "right"):
            box = person["hand_boxes"][side]
            assert (f"{side}_hand_regressor" in person["modules"]) == (box is not None)
            if box is not None:
                x, y, w, h = box
                assert w >= 1 and h >= 1 and x >= 0 and y >= 0 and x + w <= 320 and y + h <= 240
        if detector == "none":
            assert person["bbox"] == [0.0, 0.0, 320.0, 240.0] and person["reproj_px"] is None
        else:
            assert person["reproj_px"] > 0
    assert sum(box is not None for f in summary["frames"] for box in f["people"][0]["hand_boxes"].values()) >= NUM_FRAMES
    assert read_track(out / "tracks" / "track_000.npz")["frame_index"].tolist() == list(range(NUM_FRAMES))


# --------------------------------------------------------------------------------------------------
# What a new user meets: images of several sizes, a failed render, Ctrl-C, a truncated video,
# checkpoint errors
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sized_folder(demo_clip, tmp_path_factory):
    """Three of the demo clip's frames at three sizes and aspect ratios (240 x 320, 480 x 640, 360 x 160),
    with their keypoints scaled alike."""
    root = tmp_path_factory.mktemp("sized")
    images, keypoints = root / "images", root / "keypoints"
    images.mkdir()
    keypoints.mkdir()
    frames = list(open_source(demo_clip.video).frames())
    sizes = {}
    for name, i, (sx, sy) in (("a", 0, (1.0, 1.0)), ("b", 1, (2.0, 2.0)), ("c", 2, (0.5, 1.5))):
        image = cv2.resize(frames[i].image, (int(320 * sx), int(240 * sy)))
        cv2.imwrite(str(images / f"{name}.png"), image)
        people = demo_clip.detections[i].copy()
        people[:, 0] *= sx
        people[:, 1] *= sy
        write_openpose_frame(keypoints / f"{name}_keypoints.json", [people])
        sizes[name] = image.shape[:2]
    return images, keypoints, sizes


def test_images_of_different_sizes_render_each_at_its_own_size(model, sized_folder, tmp_path, capsys):
    """PNGs at each frame's size; an MP4 at the first's, the others letterboxed (the MP4 run resumes
    the PNG run's records: nothing is fitted again). Off a terminal the stages' start and end lines
    are printed."""
    images, keypoints, sizes = sized_folder
    for kind in ("png", "mp4"):
        out = tmp_path / kind
        if kind == "mp4":
            shutil.copytree(tmp_path / "png", out, ignore=shutil.ignore_patterns("render", "tracks", "summary.json"))
        options = RunOptions(mode="optimize", keypoints=keypoints, chunk=2, render=kind, resume=kind == "mp4")
        report = run_pipeline(images, out, options, regressors=NetworkRegressors(model), model=model)
        render = json.loads((out / "summary.json").read_text())["render"]
        assert report.problems == [] and render["problem"] is None and render["frames"] == 3
        if kind == "png":
            for i, (h, w) in enumerate(sizes.values()):
                assert cv2.imread(str(out / "render" / f"{i:06d}.png")).shape == (h, 2 * w, 3)  # + the side view
        else:
            assert render["size"] == [240, 640] and render["letterboxed"] == 2
            decoded = [f.image.shape for f in open_source(out / "render.mp4").frames()]
            assert decoded == [(240, 640, 3)] * 3
    err = capsys.readouterr().err
    for stage in ("frames", "export", "render"):
        assert f"fmocap: {stage} started" in err and f"fmocap: {stage} done" in err, err
    assert "fmocap: render 1/3 frames, the first frame took" in err
    assert "fmocap: frames 2/3, the first chunk took" in err


def test_a_failed_render_keeps_every_other_output_and_exits_3(model, sized_folder, tmp_path, capsys, monkeypatch,
                                                              embedded_model_path):
    from fmocap_jax.pipeline import overlay

    images, keypoints, _ = sized_folder
    drawn = []

    def failing(image, meshes, **kw):
        drawn.append(image.shape)
        if len(drawn) == 2:
            raise ValueError("no room for this frame")
        return real(image, meshes, **kw)

    real = overlay.overlay_frame
    monkeypatch.setattr(overlay, "overlay_frame", failing)
    out = tmp_path / "out"
    code = main(["run", str(images), "--keypoints", str(keypoints), "--out", str(out), "--render", "mp4",
                 "--export", "bvh", "--chunk", "2", "--quiet", "--smplx-model", str(embedded_model_path)])
    err = capsys.readouterr().err.splitlines()
    errors = [line for line in err if line.startswith("fmocap: error:")]
    assert code == 3 and len(errors) == 1, err
    assert "render" in errors[0] and "no room for this frame" in errors[0]
    summary = json.loads((out / "summary.json").read_text())
    assert "no room for this frame" in summary["render"]["problem"] and summary["render"]["frames"] == 1
    assert summary["num_frames"] == 3 and len(summary["tracks"]) == 3
    assert all((out / "tracks" / name).is_file() for t in summary["tracks"] for name in t["files"].values())
    assert len(list((out / "frames").glob("*.npz"))) == 3
    assert not [p for p in out.iterdir() if p.suffix == ".mp4" or p.name.endswith(".tmp.mp4")]


def test_ctrl_c_during_the_render_exits_130_and_resume_finishes(demo_clip, network_files, embedded_model_path,
                                                                tmp_path):
    """A real SIGINT to `fmocap run` once stderr shows the render started (its first frame compiles
    the mesh program for seconds): exit 130, one line, no traceback; the frames' records, tracks and
    summary stay (the summary says the render was interrupted); `--resume` finishes the render."""
    body, _ = network_files
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "fmocap_jax.cli", "run", str(demo_clip.video), "--out", str(out), "--detector", "none",
            "--body-checkpoint", str(body), "--smplx-model", str(embedded_model_path), "--render", "png"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(600, proc.kill)
    watchdog.start()
    try:
        before = []
        for line in proc.stderr:
            before.append(line)
            if line.startswith("fmocap: render started"):
                proc.send_signal(signal.SIGINT)
                break
        after = proc.stderr.read()
        code = proc.wait()
    finally:
        watchdog.cancel()
    assert any(line.startswith("fmocap: render started") for line in before), "".join(before)
    assert code == 130, "".join(before) + after
    assert "Traceback" not in after and "Exception ignored" not in after, after
    last = after.strip().splitlines()[-1]
    assert last.startswith("fmocap: interrupted") and "--resume" in last and str(out / "frames") in last
    assert len(list((out / "frames").glob("*.npz"))) == NUM_FRAMES
    assert (out / "tracks" / "track_000.npz").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary.get("render", {}).get("problem") == "interrupted (Ctrl-C)", "".join(before) + after
    assert summary["render"]["frames"] < NUM_FRAMES

    # The same options resumed (here in-process: nothing is left to regress, so no network compiles)
    options = RunOptions(detector="none", body_checkpoint=body, smplx_model=embedded_model_path,
                         render="png", resume=True, progress=False)  # --mode auto, the command's default
    report = run_pipeline(demo_clip.video, out, options)
    assert report.frames_resumed == NUM_FRAMES and report.problems == []
    assert len(list((out / "render").glob("*.png"))) == NUM_FRAMES
    assert json.loads((out / "summary.json").read_text())["render"]["problem"] is None


def _cut_mp4(path, images, keep: int, fps: float = 24.0) -> None:
    """`images` written as an MP4 by cv2.VideoWriter ('mp4v'), its index (moov) moved before the
    data as a streamed file has it, then the file cut after the first `keep` frames' data: the
    container still says `len(images)` frames, `keep` decode."""
    full = path.with_name("full_" + path.name)
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(full), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for image in images:
        writer.write(image)
    writer.release()
    data = full.read_bytes()
    atoms, i = {}, 0
    while i < len(data):
        size = int.from_bytes(data[i:i + 4], "big")
        atoms[data[i + 4:i + 8]] = (i, size)
        i += size
    (mdat, _), (moov, moov_size) = atoms[b"mdat"], atoms[b"moov"]
    assert mdat < moov, "OpenCV writes the index after the data"
    index = bytearray(data[moov:moov + moov_size])
    at = index.find(b"stco")
    (chunks,) = struct.unpack(">I", index[at + 8:at + 12])
    assert chunks == 1, chunks  # one chunk holds every frame, back to back
    (offset,) = struct.unpack(">I", index[at + 12:at + 16])
    index[at + 12:at + 16] = struct.pack(">I", offset + moov_size)  # the data moves behind the index
    at = index.find(b"stsz")
    uniform, count = struct.unpack(">II", index[at + 8:at + 16])
    assert uniform == 0 and count == len(images)
    sizes = struct.unpack(f">{count}I", index[at + 16:at + 16 + 4 * count])
    moved = data[:mdat] + bytes(index) + data[mdat:moov]
    path.write_bytes(moved[:offset + moov_size + sum(sizes[:keep])])


def test_a_truncated_video_is_reported_in_one_line_and_in_the_summary(demo_clip, tmp_path, capsys, embedded_model_path):
    frames = [f.image for f in open_source(demo_clip.video).frames()]
    video = tmp_path / "cut.mp4"
    _cut_mp4(video, [frames[i % NUM_FRAMES] for i in range(12)], keep=7)
    source = open_source(video)
    assert source.num_frames == 12 and len(list(source.frames())) == 7
    keypoints = tmp_path / "keypoints"
    keypoints.mkdir()
    for i in range(12):
        write_openpose_frame(keypoints / f"cut_{i:012d}_keypoints.json", [demo_clip.detections[i % NUM_FRAMES]])
    out = tmp_path / "out"
    code = main(["run", str(video), "--keypoints", str(keypoints), "--out", str(out), "--chunk", "2", "--quiet",
                 "--smplx-model", str(embedded_model_path)])
    err = capsys.readouterr().err.splitlines()
    assert code == 0, err
    short = [line for line in err if "ended early" in line]
    assert len(short) == 1 and short[0].startswith("fmocap: warning:"), err
    assert "12 frames" in short[0] and "7 decoded" in short[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["source"] == {"kind": "video", "frames_expected": 12, "frames_decoded": 7}
    assert summary["num_frames"] == 7 and any("ended early" in note for note in summary["notes"])


def test_checkpoint_errors_name_the_checkpoint_before_its_mean_file(tmp_path, capsys, demo_clip, embedded_model_path):
    base = ["run", str(demo_clip.video), "--keypoints", str(demo_clip.keypoints_dir), "--out", str(tmp_path / "out"),
            "--smplx-model", str(embedded_model_path)]
    line = one_line_error(capsys, base + ["--hand-checkpoint", str(tmp_path / "missing.pth"),
                                          "--hand-mean", str(tmp_path / "missing.pkl")], "missing.pth", "no such")
    assert "missing.pkl" not in line
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"\x13" + np.random.default_rng(0).bytes(4095))  # neither a zip nor a pickle
    line = one_line_error(capsys, base + ["--hand-checkpoint", str(junk)], "junk.pth", "unknown format")
    assert "mean_mano" not in line
    line = one_line_error(capsys, base + ["--body-checkpoint", str(tmp_path / "missing.pt"),
                                          "--hand-checkpoint", str(tmp_path / "missing.pth")], "missing.pt")
    assert "missing.pth" not in line


def test_auto_mode_fits_without_a_body_network_and_pastes_with_one():
    """`--mode auto` (the default): MediaPipe's landmarks and the mean pose are fitted (optimize),
    FrankMocap's body network is pasted (copy-paste, the paper's); no keypoints: copy-paste. The
    mode run and a note say so; an explicit mode is kept."""
    from fmocap_jax.integration.keypoints import MEDIAPIPE_HOLISTIC
    from fmocap_jax.pipeline.run import plan_run

    class Sources:
        def __init__(self, body, hands):
            self.body_source, self.hand_source = body, hands

    assert RunOptions().mode == "auto"
    for body, hands, keypoints, want in (("mediapipe_landmarks", "mediapipe_landmarks", MEDIAPIPE_HOLISTIC, "optimize"),
                                         ("mean_pose", "mean_hand", OPENPOSE_BODY25_HANDS, "optimize"),
                                         ("frankmocap_network", "frankmocap_network", OPENPOSE_BODY25_HANDS,
                                          "copy-paste"),
                                         ("frankmocap_network", "frankmocap_network", None, "copy-paste")):
        plan = plan_run(RunOptions(), Sources(body, hands), keypoints)
        assert plan.mode == want and any(note.startswith(f"--mode auto: {want}") for note in plan.notes), plan
        explicit = plan_run(RunOptions(mode="copy-paste"), Sources(body, hands), keypoints)
        assert explicit.mode == ("optimize" if body == "mean_pose" else "copy-paste")
        assert not any("--mode auto" in note for note in explicit.notes)
