"""How closely `viewer.capture.NewestFrame` plays a video file at the file's own frame rate.

Command:   .venv/bin/python experiments/bench_capture.py [--seconds 2] [--fps 20] [--rounds 3]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU).
Runtime:   about `rounds x (seconds + a fraction)` seconds.

A clip of `seconds x fps` small frames (64 x 48, MJPG AVI) is played through `NewestFrame` paced
(how `fmocap live --camera FILE` reads it) by a reader that takes every frame as soon as it arrives,
and unpaced (decoded as fast as OpenCV goes) as the reference. Printed per round: the paced play's
wall time over the clip's length (1.00x: on time; above: late, e.g. a pace that drifts with decoding
time), the latest frame's lateness against its due time, and the unpaced time (how much faster than
real time the file decodes). The tests check only what load cannot break: no paced frame is read
before its due time (`tests/test_live.py`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _clip(path: Path, frames: int, fps: float) -> Path:
    import cv2
    import numpy as np

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    for i in range(frames):
        writer.write(np.full((48, 64, 3), (i * 8) % 256, np.uint8))
    writer.release()
    return path


def _play(clip: Path, paced: bool) -> tuple[float, float, int]:
    """(wall seconds from opening to the end, the largest lateness of a frame in seconds, frames taken)."""
    from fmocap_jax.viewer.capture import NewestFrame

    opened = time.perf_counter()
    with NewestFrame(clip, paced=paced) as capture:
        frames = []
        while (frame := capture.take(timeout=5.0)) is not None:
            frames.append(frame)
    wall = time.perf_counter() - opened
    late = max(f.captured - opened - f.index / capture.fps for f in frames) if paced else 0.0
    return wall, late, len(frames)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--fps", type=float, default=20.0)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    if args.seconds <= 0 or args.fps <= 0 or args.rounds < 1:
        print("bench_capture.py: --seconds, --fps and --rounds must be positive", file=sys.stderr)
        return 2
    import fmocap_jax.pipeline.progress  # noqa: F401  (the reader thread's first import, seconds: not timed)

    frames = max(2, round(args.seconds * args.fps))
    length = (frames - 1) / args.fps  # the last frame's due time
    with tempfile.TemporaryDirectory(prefix="bench_capture_") as tmp:
        clip = _clip(Path(tmp) / "clip.avi", frames, args.fps)
        ratios = []
        for r in range(args.rounds):
            paced, late, taken = _play(clip, paced=True)
            flat, _, _ = _play(clip, paced=False)
            ratios.append(paced / length)
            print(f"round {r + 1}: paced {paced:.3f} s for a {length:.3f} s clip ({paced / length:.2f}x), "
                  f"{taken}/{frames} frames taken, latest frame {1e3 * late:.1f} ms late; "
                  f"unpaced {flat:.3f} s ({length / flat:.0f}x real time)")
    print(f"median paced / clip length: {statistics.median(ratios):.2f}x (load average {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
