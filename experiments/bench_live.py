"""Latency and frames per second of `fmocap live` on a video standing in for a camera.

Command:   .venv/bin/python experiments/bench_live.py [--seconds 6] [--mode copy-paste]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU).
Runtime:   about 1-2 minutes (most of it compiling the programs once, before the clip plays).

Input: a 640 x 480 MP4 clip (`mp4v`, 30 frames/s) of one person: scikit-image's `astronaut` scaled
to 480 rows, centred and shifted 2 px a frame (`bench_real._fit_into` / `_write_clip`).

Method: the live loop as `fmocap live --camera CLIP` runs it (`viewer/live.py`: the capture thread
plays the file at its own 30 frames/s and keeps only the newest frame, MediaPipe in video mode in a
second thread, the modules (MediaPipe's 3D landmarks, no weights), the integration, the frame's
record, the image-frame vertices, the overlay drawn and JPEG-encoded, the meshes and the status
line pushed to a viser server on a free port; no browser is connected, so nothing is sent over a
socket, but everything is encoded). The programs are compiled first (`LiveLoop.warm_up`, on the
clip's first frame), then the clip plays once. Latency: per processed frame, from its capture (the
moment the paced reader took it from the file) to the end of its push to the page; its median and
95th percentile over the processed frames after the first. frames/s: processed frames over the time
between the first and the last push. dropped: frames the source delivered that were never
processed (the newest frame always wins). Goal: >= 10 frames/s and median latency under
150 ms in copy-paste.

Last line: one JSON object with keys `fps`, `latency_ms_median`, `latency_ms_p95`, `dropped`
(and `frames_captured`, `frames_processed`, `mode`, `ms_per_frame` by stage).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_real import _fit_into, _write_clip  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="the clip's length (30 frames/s)")
    parser.add_argument("--mode", choices=("copy-paste", "optimize"), default="copy-paste")
    parser.add_argument("--no-server", action="store_true", help="push nothing (the loop alone)")
    args = parser.parse_args()
    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)  # as the command does (cli.main)
    from skimage import data

    from fmocap_jax.pipeline.run import RunOptions
    from fmocap_jax.viewer.capture import NewestFrame
    from fmocap_jax.viewer.live import LiveLoop, LivePage
    from fmocap_jax.viewer.server import start_server

    tmp = Path(tempfile.mkdtemp(prefix="bench_live_"))
    server = None
    try:
        clip = _write_clip(tmp / "clip.mp4", _fit_into(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)),
                           round(30 * args.seconds))
        options = RunOptions(mode=args.mode, detector="mediapipe", chunk=1, progress=False)
        capture = NewestFrame(clip, start=False)
        loop = LiveLoop(capture, options)
        try:
            if not args.no_server:
                server, port = start_server(8765)
                loop.page = LivePage(server, capture.image_size)
            warm = loop.warm_up(capture.first)
            stats = loop.run()
        finally:
            capture.close()
            loop.close()
        n = max(stats.processed, 1)
        seconds = {**loop.seconds, **(loop.page.seconds if loop.page is not None else {})}
        ms = {k: round(1000 * v / n, 1) for k, v in seconds.items() if k != "decode"}
        parts = np.median(np.array(stats.latency_parts_s[1:] or [(0.0,) * 4]), axis=0) * 1000
        latency_parts = dict(zip(("waiting_for_detector", "detect", "waiting_after_detect", "rest"),
                                 np.round(parts, 1).tolist()))
        result = {"fps": round(stats.fps(), 2), "latency_ms_median": round(stats.latency_ms(50), 1),
                  "latency_ms_p95": round(stats.latency_ms(95), 1), "dropped": stats.dropped,
                  "frames_captured": stats.captured, "frames_processed": stats.processed, "mode": args.mode,
                  "ms_per_frame": ms, "latency_parts_ms_median": latency_parts}
        print(f"clip: {stats.captured} frames 640x480 at 30 frames/s ({args.seconds:g} s); compiled in {warm:.1f} s")
        print(f"{args.mode}: {stats.processed} processed at {result['fps']} frames/s, latency median "
              f"{result['latency_ms_median']} ms, p95 {result['latency_ms_p95']} ms, {stats.dropped} dropped")
        print("latency parts (medians, ms): " + ", ".join(f"{k} {v}" for k, v in latency_parts.items()))
        print("ms per processed frame: " + ", ".join(f"{k} {v}" for k, v in ms.items())
              + " (detect in its own thread, overlapping the rest)")
        print(json.dumps(result))
    finally:
        if server is not None:
            server.stop()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
