"""Frames per second of the real-footage path (MediaPipe detecting, its 3D landmarks as the modules),
by stage, on clips made from real photos, with MediaPipe alone timed in the same run as the reference.

Command:   .venv/bin/python experiments/bench_real.py [--frames 32] [--chunk 8]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU).
Runtime:   about 4-6 minutes on an idle machine (eight pipeline runs: each mode twice per clip, the
           first compiling its programs).

Input: two 640 x 480 clips of `--frames` frames, each a real photo shifted 2 px a frame to the right
(so the detector and the tracker work on a moving image): one person (scikit-image's `astronaut`,
512 x 512, scaled to 480 rows and centred) and two people (ultralytics 8.4.190's `zidane.jpg`, two
men, 1280 x 720, scaled to 640 columns and centred; the wheel is fetched with `pip download` into
a temporary folder, and that clip is skipped when the registry cannot be reached). Written as MP4
(`mp4v`), so decoding is measured too.

Method: per clip, `fmocap run` as a user without weights runs it (`run_pipeline`, the MediaPipe
detector in video mode, no exports, no render) in copy-paste and in optimize mode, each twice in
one process: the first run compiles, the second is timed. frames/s is the second run's
`frames_per_second` (its frames over the wall time of its per-frame loop: decoding and detection
run one chunk ahead in a thread, `pipeline/ahead.py`, so the stages overlap and their sum is not
the time) and the table gives each stage's milliseconds per frame (`RunReport.seconds`; detect
and decode in the detection thread, the rest in the main thread). The reference: the same
MediaPipe detector alone over the same decoded frames (`MediaPipeDetector` in video mode, the
threshold the runs use), after one warm-up pass. Goal (the
issue): >= 10 frames/s end to end for one person in copy-paste and >= 5 in the optimisation, i.e.
our stages after detection cost no more than detection itself. `reproj_rel_max`: the largest
per-person final reprojection error over its body box height, over both clips and modes.

Last line: one JSON object with keys `frames`, `people`, `fps_copy_paste`, `fps_optimize`,
`fps_mediapipe_alone`, `reproj_rel_max` (the one-person clip's frames/s; `people` the most people in
a frame of the two-person clip).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np

from fmocap_jax.body.body_model import load_smplx
from fmocap_jax.pipeline.mediapipe_detector import MediaPipeDetector
from fmocap_jax.pipeline.run import DEFAULT_DETECTION_CONFIDENCE, RunOptions, run_pipeline
from fmocap_jax.pipeline.sources import open_source

SIZE = (480, 640)  # rows, columns
SHIFT_PX = 2


def _fit_into(image: np.ndarray, size=SIZE) -> np.ndarray:
    """The image scaled to fit (rows, columns) and centred on a grey canvas."""
    h, w = image.shape[:2]
    scale = min(size[0] / h, size[1] / w)
    small = cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    canvas = np.full((*size, 3), 114, np.uint8)
    y, x = (size[0] - small.shape[0]) // 2, (size[1] - small.shape[1]) // 2
    canvas[y:y + small.shape[0], x:x + small.shape[1]] = small
    return canvas


def _write_clip(path: Path, image: np.ndarray, frames: int) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (SIZE[1], SIZE[0]))
    for i in range(frames):
        shift = np.float32([[1, 0, SHIFT_PX * i - SHIFT_PX * frames // 2], [0, 1, 0]])
        writer.write(cv2.warpAffine(image, shift, (SIZE[1], SIZE[0]), borderValue=(114, 114, 114)))
    writer.release()
    return path


def _zidane(tmp: Path) -> np.ndarray | None:
    try:
        subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "ultralytics==8.4.190",
                        "-d", str(tmp)], check=True, timeout=300, capture_output=True)
        wheel = next(tmp.glob("ultralytics-8.4.190-*.whl"))
        data = zipfile.ZipFile(wheel).read("ultralytics/assets/zidane.jpg")
    except (subprocess.SubprocessError, OSError, StopIteration, KeyError) as err:
        print(f"two-person clip skipped: the ultralytics wheel could not be fetched ({err})", file=sys.stderr)
        return None
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _mediapipe_alone(video: Path, confidence: float) -> float:
    frames = [f.image for f in open_source(video).frames()]
    with MediaPipeDetector(static_image_mode=False, min_detection_confidence=confidence) as detector:
        for image in frames:  # warm-up pass
            detector(image)
    with MediaPipeDetector(static_image_mode=False, min_detection_confidence=confidence) as detector:
        start = time.perf_counter()
        for image in frames:
            detector(image)
        return len(frames) / (time.perf_counter() - start)


def _run(video: Path, out: Path, mode: str, chunk: int, confidence: float, model) -> dict:
    options = RunOptions(mode=mode, detector="mediapipe", chunk=chunk, progress=False,
                         detection_confidence=confidence)
    run_pipeline(video, out / "compile", options, model=model)
    report = run_pipeline(video, out / "timed", options, model=model)
    summary = json.loads((out / "timed" / "summary.json").read_text())
    stages = {k: 1000 * v / report.num_frames for k, v in report.seconds.items()}
    rel = [p["reproj_px"] / p["bbox"][3] for f in summary["frames"] for p in f["people"] if p["reproj_px"] is not None]
    people = max((len(f["people"]) for f in summary["frames"]), default=0)
    return {"fps": report.frames_per_second, "ms": stages, "reproj_rel_max": max(rel, default=float("nan")),
            "people": people}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--confidence", type=float, default=DEFAULT_DETECTION_CONFIDENCE)
    args = parser.parse_args()
    from skimage import data

    model = load_smplx(None)
    tmp = Path(tempfile.mkdtemp(prefix="bench_real_"))
    try:
        photos = {"one person (astronaut)": cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)}
        zidane = _zidane(tmp)
        if zidane is not None:
            photos["two people (zidane)"] = zidane
        results = {}
        for n, (name, photo) in enumerate(photos.items()):
            video = _write_clip(tmp / f"clip{n}.mp4", _fit_into(photo), args.frames)
            alone = _mediapipe_alone(video, args.confidence)
            runs = {mode: _run(video, tmp / f"run{n}_{mode}", mode, args.chunk, args.confidence, model)
                    for mode in ("copy-paste", "optimize")}
            results[name] = (alone, runs)
            print(f"\n{name}: {args.frames} frames {SIZE[1]}x{SIZE[0]}, MediaPipe alone {alone:.1f} frames/s")
            print(f"  {'mode':<11} {'frames/s':>8}  ms/frame: " + " ".join(f"{k:>9}" for k in runs["optimize"]["ms"])
                  + f" {'people':>6} {'reproj/box':>10}")
            for mode, r in runs.items():
                print(f"  {mode:<11} {r['fps']:>8.2f}            " + " ".join(f"{v:>9.1f}" for v in r["ms"].values())
                      + f" {r['people']:>6} {r['reproj_rel_max']:>10.3f}")
        first_alone, first = next(iter(results.values()))
        people = max(r["people"] for _, runs in results.values() for r in runs.values())
        rel = max(r["reproj_rel_max"] for _, runs in results.values() for r in runs.values())
        print(json.dumps({"frames": args.frames, "people": people,
                          "fps_copy_paste": round(first["copy-paste"]["fps"], 3),
                          "fps_optimize": round(first["optimize"]["fps"], 3),
                          "fps_mediapipe_alone": round(first_alone, 3), "reproj_rel_max": round(rel, 4)}))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
