"""`fmocap view DIR`: a finished run's page, checked in headless Chromium, and its pure helpers.

The module's run: conftest's shared demo clip (8 frames of 240 x 320, the embedded synthetic model)
through `fmocap run`'s pipeline with the simulated modules, copy-and-paste, `--render png` (as
`fmocap demo` builds its runs; no fit, so nothing compiles that only a fit needs).
The browser test starts `python -m fmocap_jax.cli view` on a port that is taken, screenshots the
page and checks what a person would: the page is not blank, the frame's image is in the panel and
is the overlay (not the plain frame), the 3D view holds a mesh in track 0's colour. Its screenshot
is kept in `test-artifacts/` (git-ignored) and in the test's tmp_path.
"""

from __future__ import annotations

import json
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from browser import hue_pixels
from helpers import DEMO_CLIP_FRAMES, DEMO_CLIP_SIZE
from fmocap_jax.cli import main as cli_main
from fmocap_jax.viewer.run_folder import (FLEXION_JOINTS, flexion_degrees, modules_markdown, open_run_folder,
                                          status_line, track_series)
from fmocap_jax.viewer.scene import track_colour

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"
NUM_FRAMES = DEMO_CLIP_FRAMES


@pytest.fixture(scope="module")
def demo_run(demo_clip, tmp_path_factory):
    """(run folder, the clip's video): the demo clip run as `fmocap demo` runs it, rendered to PNGs."""
    from fmocap_jax.body.body_model import load_smplx
    from fmocap_jax.pipeline.run import RunOptions, run_pipeline
    from fmocap_jax.pipeline.simulated import SimulatedRegressors

    out = tmp_path_factory.mktemp("view") / "run"
    truth = demo_clip.truth
    options = RunOptions(mode="copy-paste", detector="openpose", keypoints=demo_clip.keypoints_dir, render="png",
                         progress=False)
    simulated = SimulatedRegressors(truth.params, truth.camera, truth.crop)
    with pytest.warns(UserWarning):  # the simulated modules' errors: poor_fit warnings
        run_pipeline(demo_clip.video, out, options, regressors=simulated, model=load_smplx(None))
    return out, demo_clip.video


def _plain_frame(video: Path, index: int = 0) -> np.ndarray:
    from fmocap_jax.pipeline.sources import open_source

    return next(iter(open_source(video).frames(start=index))).image


def _copy_run(run: Path, dest: Path, *, render: bool = True) -> Path:
    shutil.copytree(run, dest, ignore=None if render else shutil.ignore_patterns("render"))
    if not render:
        summary = json.loads((dest / "summary.json").read_text())
        summary.pop("render", None)
        (dest / "summary.json").write_text(json.dumps(summary))
    return dest


# --------------------------------------------------------------------------------------------------
# The page in a real browser
# --------------------------------------------------------------------------------------------------

class _Lines:
    """A subprocess's stderr, line by line, read on a thread (so waiting can time out)."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def wait_for(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r} in {timeout_s} s; stderr so far: {self.lines}")


def _find_image(screen: np.ndarray, image: np.ndarray, widths) -> tuple[float, tuple[int, int], tuple[int, int]]:
    """Where `image` (resized to one of `widths`, its aspect kept) best matches `screen` (both BGR):
    (normalised correlation, (x, y) top-left, (w, h))."""
    grey = cv2.cvtColor(screen, cv2.COLOR_BGR2GRAY)
    best = (-1.0, (0, 0), (0, 0))
    for w in widths:
        h = round(w * image.shape[0] / image.shape[1])
        if h >= grey.shape[0] or w >= grey.shape[1]:
            continue
        template = cv2.cvtColor(cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY)
        scores = cv2.matchTemplate(grey, template, cv2.TM_CCOEFF_NORMED)
        _, score, _, at = cv2.minMaxLoc(scores)
        if score > best[0]:
            best = (float(score), at, (w, h))
    return best


def _holds_a_mesh(shot: np.ndarray) -> bool:
    """Whether the left two thirds (the 3D view, the browser's corner notice left out) hold track 0's
    colour: the screenshot's retry condition."""
    view = shot[:, : int(shot.shape[1] * 0.6)].copy()
    view[:170, :330] = 255
    return int(hue_pixels(view, track_colour(0)).sum()) > 3000


def test_page_in_chromium_shows_the_overlay_and_the_mesh_on_a_taken_port(demo_run, tmp_path):
    from browser import require_chromium, screenshot

    require_chromium()
    run, video = demo_run
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        started = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "fmocap_jax.cli", "view", str(run), "--port", str(port)],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            lines = _Lines(proc.stderr)
            said = lines.wait_for("is taken", 240)
            serving = lines.wait_for("serving on", 60)
            chosen = int(serving.rsplit(":", 1)[1].strip("/"))
            assert chosen != port and said == f"fmocap: port {port} is taken: using {chosen}"
            assert serving == f"serving on http://127.0.0.1:{chosen}/"
            lines.wait_for("Ctrl-C stops", 120)  # the page's content is built
            ready_s = time.perf_counter() - started
            shot_path = tmp_path / "view_demo.png"
            started = time.perf_counter()
            shot = screenshot(f"http://127.0.0.1:{chosen}/", shot_path, until=_holds_a_mesh)
            shot_s = time.perf_counter() - started
            ARTIFACTS.mkdir(exist_ok=True)
            shutil.copy(shot_path, ARTIFACTS / "view_demo.png")
            print(f"fmocap view ready in {ready_s:.1f} s; screenshot {shot_s:.1f} s")
            assert proc.poll() is None, f"fmocap view exited: {lines.lines}"
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                code = proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                raise
            finally:
                proc.stderr.close()
    assert code == 0, lines.lines

    # Not blank: the page drew something (a blank page is one colour).
    assert shot.std() > 10, "the screenshot is blank"

    # The panel's frame image is the run's render of frame 0 (its overlay, the side view cut off) ...
    render = cv2.imread(str(run / "render" / "000000.png"))
    render = render[:, : render.shape[1] // 2]
    score, (x, y), (w, h) = _find_image(shot, render, range(200, 640, 4))
    assert score > 0.8, f"the frame's image is not on the page (best match {score:.2f})"
    shown = shot[y:y + h, x:x + w].astype(np.float64)
    plain = cv2.resize(_plain_frame(video), (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
    overlay = cv2.resize(render, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
    # ... which differs from the plain frame where the meshes are drawn over it.
    drawn = np.abs(overlay - plain).max(axis=2) > 40
    assert drawn.sum() > 500, drawn.sum()
    from_plain, from_overlay = np.abs(shown - plain)[drawn].mean(), np.abs(shown - overlay)[drawn].mean()
    assert from_plain > 20 and from_plain > 3 * from_overlay, (from_plain, from_overlay)

    # The 3D view (left of the panel) holds a mesh in track 0's colour; the browser's own notices in
    # the top-left corner are left out.
    view = shot[:, : max(0, x - 20)].copy()
    view[:170, :330] = 255
    mesh = hue_pixels(view, track_colour(0))
    assert mesh.sum() > 3000, f"only {mesh.sum()} pixels of track 0's colour in the 3D view"
    ys, xs = np.nonzero(mesh)
    assert np.ptp(ys) > 100 and np.ptp(xs) > 40, "the coloured pixels do not make a person-sized shape"


# --------------------------------------------------------------------------------------------------
# Folders that cannot be shown: one line, exit 2
# --------------------------------------------------------------------------------------------------

def _view_error(argv, capsys) -> str:
    assert cli_main(["view", *map(str, argv)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    return err


def test_a_missing_folder_is_one_line(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert _view_error([missing], capsys) == f"fmocap: error: {missing}: no such run folder"


def test_an_unfinished_run_is_one_line(demo_run, tmp_path, capsys):
    run = _copy_run(demo_run[0], tmp_path / "run")
    (run / "summary.json").unlink()
    assert _view_error([run], capsys) == (f"fmocap: error: {run} is unfinished: summary.json is missing "
                                          f"(finish it with fmocap run --resume)")


def test_an_older_record_is_one_line_naming_the_file(demo_run, tmp_path, capsys):
    from fmocap_jax.pipeline import records

    run = _copy_run(demo_run[0], tmp_path / "run")
    path = records.record_path(run, 3)
    with np.load(path) as data:
        older = {k: data[k] for k in ("meta", *records._OLDER_ARRAYS)}
    with open(path, "wb") as f:
        np.savez(f, **older)
    err = _view_error([run], capsys)
    assert str(path) in err and "older" in err


def test_a_missing_track_file_is_one_line(demo_run, tmp_path, capsys):
    run = _copy_run(demo_run[0], tmp_path / "run")
    (run / "tracks" / "track_000.npz").unlink()
    err = _view_error([run], capsys)
    assert "track_000.npz is missing" in err


# --------------------------------------------------------------------------------------------------
# The frame's image without a render, and with the input moved
# --------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def model():
    from fmocap_jax.body.body_model import load_smplx

    return load_smplx(None)


def test_without_a_render_the_input_frame_gets_the_tracks_meshes(demo_run, model, tmp_path):
    from fmocap_jax.viewer.run_view import FrameImages, MeshCache

    run_dir, video = demo_run
    run = open_run_folder(_copy_run(run_dir, tmp_path / "run", render=False))
    assert run.render_pngs == [None] * NUM_FRAMES
    images = FrameImages(run, MeshCache(model, run.tracks), np.asarray(model.faces))
    assert images.problem is None
    for frame in (5, 2, 6):  # out of order: the video is reopened to go back
        rgb = images.image(frame)
        plain = _plain_frame(video, frame)[:, :, ::-1]
        assert rgb.shape == plain.shape
        changed = np.abs(rgb.astype(int) - plain).max(axis=2) > 30
        assert 2000 < changed.sum() < 0.5 * changed.size, changed.sum()  # a person's mesh, not the whole frame
        assert hue_pixels(np.ascontiguousarray(rgb[:, :, ::-1]), track_colour(0))[changed].mean() > 0.3


def test_an_input_moved_away_still_shows_meshes_and_plots(demo_run, model, tmp_path):
    from fmocap_jax.viewer.run_view import FrameImages, MeshCache

    run_dir = _copy_run(demo_run[0], tmp_path / "run", render=False)
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["input"] = str(tmp_path / "moved.mp4")
    (run_dir / "summary.json").write_text(json.dumps(summary))
    run = open_run_folder(run_dir)
    meshes = MeshCache(model, run.tracks)
    images = FrameImages(run, meshes, np.asarray(model.faces))
    assert images.image(0) is None
    assert images.problem.startswith(f"input not found: {tmp_path / 'moved.mp4'}")
    (t, row), = run.people_at(0)
    vertices = meshes.vertices(t, row)
    assert vertices.shape == (int(np.asarray(model.faces).max()) + 1, 3)
    assert np.isfinite(vertices).all()
    h, w = run.image_size
    centre = vertices[:, :2].mean(axis=0)
    assert 0 < centre[0] < w and 0 < centre[1] < h  # the person stands in the frame


# --------------------------------------------------------------------------------------------------
# Pure helpers
# --------------------------------------------------------------------------------------------------

def test_flexion_is_the_joint_rotation_angle_in_degrees():
    pose = np.zeros((3, 21, 3))
    pose[1, FLEXION_JOINTS["left elbow"] - 1] = [0.0, np.pi / 2, 0.0]
    pose[2, FLEXION_JOINTS["right knee"] - 1] = [0.3, -0.4, 0.0]  # 0.5 rad about some axis
    angles = flexion_degrees(pose)
    assert set(angles) == {"left elbow", "right elbow", "left knee", "right knee"}
    np.testing.assert_allclose(angles["left elbow"], [0.0, 90.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(angles["right knee"], [0.0, 0.0, np.degrees(0.5)], atol=1e-9)
    np.testing.assert_allclose(angles["right elbow"], 0.0)
    assert FLEXION_JOINTS == {"left elbow": 18, "right elbow": 19, "left knee": 4, "right knee": 5}


def test_timeline_data_of_the_demo_run(demo_run):
    run = open_run_folder(demo_run[0])
    assert run.num_frames == NUM_FRAMES and run.track_ids == [0]
    assert run.fps == pytest.approx(24.0)  # the demo clip's rate
    assert run.image_size == DEMO_CLIP_SIZE
    assert all(p is not None for p in run.render_pngs)
    assert [run.people_at(f) for f in range(NUM_FRAMES)] == [[(0, f)] for f in range(NUM_FRAMES)]
    series = track_series(run.tracks[0])
    np.testing.assert_array_equal(series.frames, np.arange(NUM_FRAMES))
    summary_reproj = [f["people"][0]["reproj_px"] for f in run.summary["frames"]]
    np.testing.assert_allclose(series.reproj_px, summary_reproj, rtol=1e-3)
    assert all(a.shape == (NUM_FRAMES,) and np.isfinite(a).all() and (a >= 0).all() and (a <= 180).all()
               for a in series.angles.values())
    text = modules_markdown(run.summary, 0)
    assert f"({NUM_FRAMES} frames)" in text and f"`copy_and_paste`: {NUM_FRAMES}" in text
    assert "body simulated" in text
    assert status_line(3, 8, 1) == "frame 3 / 8, 1 person"
    assert status_line(0, 8, 2) == "frame 0 / 8, 2 people"


def test_scrubbing_and_playing_move_the_page_through_the_frames(demo_run, model, capsys):
    """The page's state on the server (no browser): the slider shows a frame, play runs to the end at
    the run's rate and stops there."""
    from fmocap_jax.viewer.run_view import RunView
    from fmocap_jax.viewer.server import start_server

    run = open_run_folder(demo_run[0])
    server, _ = start_server(18600)
    try:
        view = RunView(server, run, model)
        assert view.status.content == "frame 0 / 8, 1 person" and view.image.visible
        first_image = view.image.image.copy()
        view.slider.value = 5  # what a drag of the slider does, through its callback
        assert view.status.content == "frame 5 / 8, 1 person"
        assert not np.array_equal(view.image.image, first_image)
        assert set(view.people._shown) == {"/people/track_0"}
        started = time.perf_counter()
        view.toggle()
        assert view.play.label == "pause"
        deadline = time.monotonic() + 30
        while view.play.label == "pause" and time.monotonic() < deadline:
            time.sleep(0.02)
        played_s = time.perf_counter() - started
        assert view.play.label == "play" and int(view.slider.value) == NUM_FRAMES - 1
        assert view.status.content == f"frame {NUM_FRAMES - 1} / 8, 1 person"
        assert played_s >= (NUM_FRAMES - 1 - 5) / run.fps * 0.9  # not faster than the clip
        print(f"played frames 5-7 in {played_s:.2f} s at {run.fps:g} fps")
        view.close()
    finally:
        server.stop()
    assert "serving on http://127.0.0.1:" in capsys.readouterr().err


class _RecordingGui:
    """The parts of viser's GUI API `_plots` calls, recording what it is given."""

    def __init__(self):
        self.plots, self.texts = [], []

    def add_folder(self, *args, **kwargs):
        import contextlib

        return contextlib.nullcontext()

    def add_uplot(self, data, series, **kwargs):
        self.plots.append((kwargs.get("title"), [np.asarray(d) for d in data]))

    def add_markdown(self, text):
        self.texts.append(text)


def test_frames_without_a_reprojection_error_are_left_out_of_its_plot(demo_run):
    from types import SimpleNamespace

    from fmocap_jax.viewer.run_view import _plots

    run = open_run_folder(demo_run[0])
    track = dict(run.tracks[0])
    track["reproj_px"] = np.asarray(track["reproj_px"], np.float64).copy()
    track["reproj_px"][[2, 5]] = np.nan
    run.tracks[0] = track
    gui = _RecordingGui()
    _plots(SimpleNamespace(gui=gui), run)
    (title, (frames, values)), (angles_title, angles) = gui.plots
    assert title == "reprojection error (px)" and angles_title == "flexion (degrees)"
    np.testing.assert_array_equal(frames, [0, 1, 3, 4, 6, 7])
    assert np.isfinite(values).all() and (values > 0).all()
    assert len(angles) == 5 and all(len(a) == NUM_FRAMES for a in angles)
    track["reproj_px"][:] = np.nan
    gui = _RecordingGui()
    _plots(SimpleNamespace(gui=gui), run)
    assert [t for t, _ in gui.plots] == ["flexion (degrees)"]
    assert "*no reprojection error recorded*" in gui.texts
