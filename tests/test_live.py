"""`fmocap live`: the newest-frame capture, bad cameras, a recorded run, and the page in a real browser.

A video file stands in for the camera (there is no webcam here): scikit-image's astronaut, 640 x 480,
swaying left and right. Screenshots go to `test-artifacts/` at the repository root.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from fmocap_jax.cli import main
from fmocap_jax.viewer.capture import CaptureError, NewestFrame, parse_camera

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
SIZE = (480, 640)


def _astronaut() -> np.ndarray:
    from skimage import data

    image = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)
    small = cv2.resize(image, (480, 480), interpolation=cv2.INTER_AREA)
    canvas = np.full((*SIZE, 3), 114, np.uint8)
    canvas[:, 80:560] = small
    return canvas


def _write_clip(path: Path, frames: int, fps: float = 30.0, image: np.ndarray | None = None) -> Path:
    """A clip of the astronaut swaying +-40 px with a 4 s period (stays in the picture however long)."""
    image = _astronaut() if image is None else image
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (SIZE[1], SIZE[0]))
    for i in range(frames):
        shift = 40.0 * math.sin(2 * math.pi * i / (4 * fps))
        m = np.float32([[1, 0, shift], [0, 1, 0]])
        writer.write(cv2.warpAffine(image, m, (SIZE[1], SIZE[0]), borderValue=(114, 114, 114)))
    writer.release()
    return path


def _numbered_clip(path: Path, frames: int, fps: float) -> Path:
    """Frames whose first pixel row holds their index (grey level), for pacing and dropping tests."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    for i in range(frames):
        writer.write(np.full((48, 64, 3), (i * 8) % 256, np.uint8))
    writer.release()
    return path


# --------------------------------------------------------------------------------------------------
# the capture: newest frame only, drops counted, files paced
# --------------------------------------------------------------------------------------------------

def test_parse_camera():
    assert parse_camera("0") == 0 and parse_camera(2) == 2 and parse_camera(" 1 ") == 1
    assert parse_camera("clip.mp4") == "clip.mp4" and parse_camera("rtsp://host/x") == "rtsp://host/x"


def test_a_file_is_paced_at_its_frame_rate(tmp_path):
    clip = _numbered_clip(tmp_path / "n.avi", 20, fps=20.0)  # 1 s
    opened = time.perf_counter()
    with NewestFrame(clip) as capture:
        assert capture.paced and capture.fps == pytest.approx(20.0)
        frames = []
        while (frame := capture.take(timeout=5.0)) is not None:
            frames.append(frame)
    assert capture.ended and not capture.lost
    taken = [f.index for f in frames]
    # not decoded flat out: no frame is read before its time in the file (frame i at i / 20 s after
    # the start, which is after `opened`). Load only delays frames, so this holds on any machine; how
    # close to its own second the clip plays is measured by experiments/bench_capture.py.
    early = [f.index / capture.fps - (f.captured - opened) for f in frames]
    assert max(early) <= 1e-3, early  # (a timed wait may wake a clock tick early)
    assert taken == sorted(taken) and taken[-1] == 19
    assert capture.captured == 20 and capture.dropped + len(taken) == 20


def test_a_slow_reader_gets_the_newest_frame_and_the_drops_are_counted(tmp_path):
    clip = _numbered_clip(tmp_path / "n.avi", 30, fps=60.0)  # 0.5 s
    with NewestFrame(clip) as capture:
        time.sleep(1.0)  # the whole file has played meanwhile
        frame = capture.take(timeout=1.0)
        assert frame is not None and frame.index == 29  # only the newest is kept
        assert capture.take(timeout=0.5) is None  # nothing else waited: the buffer is one slot
    assert capture.dropped == 29 and capture.captured == 30


def test_not_started_until_asked(tmp_path):
    clip = _numbered_clip(tmp_path / "n.avi", 10, fps=30.0)
    capture = NewestFrame(clip, start=False)
    try:
        assert capture.first.shape == (48, 64, 3)
        assert capture.take(timeout=0.3) is None and capture.captured == 0
        capture.start()
        assert capture.take(timeout=2.0).index == 0
    finally:
        capture.close()


def test_unopenable_sources_raise_one_line(tmp_path):
    with pytest.raises(CaptureError, match="no such file"):
        NewestFrame(tmp_path / "missing.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(CaptureError) as err:
        NewestFrame(junk)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("camera", ["97", "missing.mp4", "junk.mp4"])
def test_bad_camera_exits_2_with_one_line(tmp_path, capsys, camera):
    (tmp_path / "junk.mp4").write_bytes(b"\x00" * 4096)
    code = main(["live", "--camera", str(tmp_path / camera) if not camera.isdigit() else camera,
                 "--port", "18931"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    errors = [line for line in err if line.startswith("fmocap: error:")]
    assert len(errors) == 1 and "--camera" in errors[0], err


# --------------------------------------------------------------------------------------------------
# a recorded run: the same run folder as fmocap run
# --------------------------------------------------------------------------------------------------

def test_record_writes_a_complete_run_folder(tmp_path, capsys):
    clip = _write_clip(tmp_path / "clip.mp4", 90)  # 3 s at 30 frames/s
    out = tmp_path / "rec"
    code = main(["live", "--camera", str(clip), "--port", "18941", "--record", str(out), "--max-frames", "6"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "serving on http://127.0.0.1:" in err
    summary = json.loads((out / "summary.json").read_text())
    assert 1 <= summary["num_frames"] <= 6
    assert summary["mode"] == "optimize" and summary["detector"] == "mediapipe"  # auto: landmarks are fitted
    assert summary["source"]["kind"] == "video" and summary["source"]["frames_processed"] == summary["num_frames"]
    assert summary["tracks"], "the astronaut makes a track"
    assert all(f["people"] for f in summary["frames"])
    track = summary["tracks"][0]
    assert (out / "tracks" / track["files"]["motion"]).is_file()
    assert (out / "tracks" / track["files"]["bvh"]).is_file()
    assert (out / "run.json").is_file()
    assert len(list((out / "frames").glob("*.npz"))) == summary["num_frames"]
    # a second live run into the same folder is refused (one line, exit 2)
    assert main(["live", "--camera", str(clip), "--record", str(out)]) == 2


def test_optimize_mode_warm_starts_each_followed_person(tmp_path, capsys):
    clip = _write_clip(tmp_path / "clip.mp4", 90)
    out = tmp_path / "rec"
    code = main(["live", "--camera", str(clip), "--port", "18943", "--record", str(out), "--max-frames", "4",
                 "--mode", "optimize"])
    err = capsys.readouterr().err
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "optimize"
    people = [f["people"][0] for f in summary["frames"]]
    assert len(people) >= 2 and all("optimization" in p["modules"] for p in people)
    assert [p["warm_start"] for p in people] == [False] + [True] * (len(people) - 1)
    assert all(p["reproj_px"] is not None and p["reproj_px"] < 0.05 * 480 for p in people)


class _FailingRead:
    """An OpenCV capture whose reads fail after `good` frames (a camera unplugged)."""

    def __init__(self, inner, good: int):
        self.inner, self.good = inner, good

    def read(self):
        self.good -= 1
        return self.inner.read() if self.good >= 0 else (False, None)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_a_camera_lost_mid_run_keeps_and_finalises_the_frames(tmp_path, capsys, monkeypatch):
    import fmocap_jax.viewer.capture as capture_module

    class LostAfterTen(NewestFrame):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.kind = "stream"  # a failed read is a stream's loss, not a file's end
            self._capture = _FailingRead(self._capture, 10)

    monkeypatch.setattr(capture_module, "NewestFrame", LostAfterTen)
    clip = _write_clip(tmp_path / "clip.mp4", 300)
    out = tmp_path / "rec"
    code = main(["live", "--camera", str(clip), "--port", "18945", "--record", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "fmocap: warning: the camera " in err and "was lost after 11 frames" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["source"]["ended"] == "lost" and summary["source"]["frames_captured"] == 11
    assert 1 <= summary["num_frames"] <= 11 and summary["tracks"]
    assert len(list((out / "frames").glob("*.npz"))) == summary["num_frames"]


# --------------------------------------------------------------------------------------------------
# the page in headless Chromium
# --------------------------------------------------------------------------------------------------

def _wait_for_serving(process, timeout_s: float) -> tuple[str, list[str]]:
    lines = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line:
            if process.poll() is not None:
                break
            continue
        lines.append(line.rstrip())
        if line.startswith("serving on "):
            return line.split()[-1], lines
    raise AssertionError("no serving line:\n" + "\n".join(lines))


def _orange_pixels(image_bgr: np.ndarray, rgb) -> int:
    """Pixels of the track colour's hue (any shade): R, G, B in the colour's proportions."""
    r, g, b = (image_bgr[..., 2].astype(float), image_bgr[..., 1].astype(float), image_bgr[..., 0].astype(float))
    total = r + g + b + 1e-6
    want = np.array(rgb, float) / sum(rgb)
    close = (np.abs(r / total - want[0]) < 0.06) & (np.abs(g / total - want[1]) < 0.06) & \
            (np.abs(b / total - want[2]) < 0.06) & (total > 120)
    return int(close.sum())


def test_live_page_in_a_browser(tmp_path):
    from browser import hue_pixels, require_chromium, screenshot

    from fmocap_jax.viewer.scene import track_colour

    require_chromium()
    # 300 s at 5 fps: plays on while the (slow) screenshots are taken; written in ~7 s (30 fps: 42 s),
    # and the page shows the newest frame the fit kept up with either way
    clip = _write_clip(tmp_path / "clip.mp4", 5 * 300, fps=5.0)
    out = tmp_path / "rec"
    ARTIFACTS.mkdir(exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    process = subprocess.Popen([sys.executable, "-m", "fmocap_jax.cli", "live", "--camera", str(clip),
                                "--port", "18951", "--record", str(out),
                                # the page is the check here; live's fit is test_optimize_mode_warm_starts_...
                                "--mode", "copy-paste"],
                               cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    try:
        url, lines = _wait_for_serving(process, 400)
        time.sleep(3.0)
        first = screenshot(url, ARTIFACTS / "live_1.png", wait_ms=8000)
        time.sleep(2.0)
        second = screenshot(url, ARTIFACTS / "live_2.png", wait_ms=8000, until=lambda shot: hue_pixels(
            shot[200:, :int(shot.shape[1] * 0.66)], track_colour(0)).sum() > 3000)
    finally:
        process.send_signal(signal.SIGINT)
        try:
            _, rest = process.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            process.kill()
            rest = process.communicate()[1]
    assert process.returncode == 0, rest
    for shot in (first, second):
        assert shot.std() > 10, "blank page"
    # the overlay: the track's colour drawn over the camera image in the panel (the plain frame holds
    # some of that hue, the astronaut's suit: the overlay must add a lot more), and shaded in the 3D view
    colour = track_colour(0)
    plain = _astronaut()
    plain_share = _orange_pixels(plain, colour) / plain[..., 0].size
    h, w = second.shape[:2]
    panel_x = int(w * 0.66)  # viser's panel sits on the right ("large" control width)
    panel = second[:, panel_x:]
    not_white = int((panel.min(axis=2) < 235).sum())
    assert not_white > 20000, "no camera image in the panel"
    share = _orange_pixels(panel, colour) / not_white
    assert share > plain_share + 0.1, (share, plain_share)
    assert hue_pixels(second[200:, :panel_x], colour).sum() > 3000, "no mesh in the 3D view"
    # the frame counter advanced (and the image moved): the two screenshots differ in the panel
    assert np.abs(first[:, panel_x:].astype(int) - second[:, panel_x:].astype(int)).sum() > 0
    # Ctrl-C finalised the run folder
    summary = json.loads((out / "summary.json").read_text())
    assert summary["num_frames"] >= 2 and summary["source"]["ended"] == "interrupted", summary["source"]
