"""The same photo through `fmocap run` twice, each in a fresh process, with a fresh compile cache.

Command:   .venv/bin/python experiments/bench_startup.py [--mode copy-paste]
           .venv/bin/python experiments/bench_startup.py --programs
Hardware:  the project's 2-core x86-64 CPU machine (no GPU).
Runtime:   about 5 minutes under a load average of 10-16 (the first run compiles every program);
           `--programs` about 10.

Input: scikit-image's `astronaut` (512 x 512, one person), written as a PNG; `fmocap run PHOTO --out
DIR --quiet` with the defaults (MediaPipe, no weights: MediaPipe's 3D landmarks stand in for the
modules; `--mode` as given, copy-and-paste by default) and the embedded model passed by path (so the
fresh cache folder need not rebuild it).

Method: `$FMOCAP_CACHE` is a new empty folder (and `JAX_COMPILATION_CACHE_DIR` and
`FMOCAP_NO_COMPILE_CACHE` are removed from the environment), so the first run compiles every
program and keeps it in `$FMOCAP_CACHE/xla`; the second, the same command into another `--out`,
loads them. Each run's wall time is from starting the process to its exit; its CPU time (user +
system) from `resource.getrusage(RUSAGE_CHILDREN)`, steadier than wall time on a shared machine.
Where the second run's time goes: the same interpreter only importing what `fmocap run` imports
(`imports_s`), and the run's own stage times as it prints them (`stages`). The cache's entries are
counted after each run: the second should add none (every program loaded).

`--programs` counts instead the XLA programs one process builds (`progress.CompileCount`, the
persistent cache off) for photos of 1 to 8 people and then image sequences of 1 to 30 frames (one
person a frame, chunks of 8), through `run_pipeline` with OpenPose keypoints and no weights (the
demo clip's frames and keypoints, a photo of k people being k frames side by side), then through
MediaPipe (its landmarks as the modules) on k astronauts side by side: each input's new programs,
which the batch buckets keep to the first input's and few more.

Goal: the second run at most 25% of the first.

Result (this 2-core machine beside other jobs, load average 3-5; copy-and-paste; "before" is this
bench on the tree before a run's 39 programs became 5 and scipy, optax and optimistix left its
imports, run back to back with "after"): before, first run 70.2 s wall / 44.7 s CPU, second 27.3 s /
17.2 s CPU (39% wall, 38% CPU); after, first 50.4 s / 34.3 s CPU, second 10.4 s / 9.7 s CPU (21%
wall, 28% CPU). An earlier pair (load ~3): before 37.7 -> 14.0 s CPU, after (the programs only)
30.8 -> 11.5 s CPU, both 37%. **Goal met in wall time in the last pair, not in CPU time.** The
cache holds 5 entries (0.4 MB) and the second run adds none. What the second run spends (CPU):
imports 3.6-4.9 s (`imports_cpu_s`; jax ~2.6, MediaPipe ~1.2 with matplotlib ~0.9), JAX tracing
and lowering the 5 programs ~3 s (the cache's key is the lowered program, so it cannot skip them),
reading the model file ~1 s, MediaPipe's models and detection. Lower would take storing the lowered
programs too (`jax.export`).

`--programs` (one run, counted before the eager array conversions were removed, so the first
photo's count is now lower): the first photo builds 23 programs (the mean-pose start, the fit, the
copy-and-paste prior, the track's joints, array conversions); photos of 2-8 people and sequences of
1, 5, 8, 13 and 30 frames build none more; through MediaPipe, the first photo adds 3 (the landmark
bodies, the reprojection, a conversion) and of 2-8 astronauts (MediaPipe finds all k) only the
8-body bucket's landmark program (and a conversion) at 5 people: 5 programs after the first photo
over 20 inputs. (The astronauts' hands are not detected, so the hand buckets are not exercised.)

Last line: one JSON object with keys `first_s`, `second_s`, `ratio` (second / first, wall),
`first_cpu_s`, `second_cpu_s`, `cpu_ratio`, `imports_s`, `cache_entries`, `entries_added_by_second`,
`cache_mb`, `second_stages` (the second run's stage seconds), `mode`; with `--programs`,
`new_programs` (per input) and `after_the_first_input`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

IMPORTS = ("import jax, jax.numpy; import fmocap_jax.cli, fmocap_jax.pipeline.run, fmocap_jax.pipeline.exports, "
           "fmocap_jax.pipeline.mediapipe_detector, fmocap_jax.regressors.mediapipe; import mediapipe, cv2")
"""What a run imports before its first frame (timed apart as `imports_s`)."""


def _timed(argv: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """Run `argv`; `(wall seconds, CPU seconds, stdout)`; exits with its stderr where it fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done.stdout


def _entries(folder: Path) -> tuple[int, float]:
    files = [p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")] if folder.is_dir() else []
    return len(files), sum(p.stat().st_size for p in files) / 2**20


def _stages(stdout: str) -> dict[str, float]:
    line = next((ln for ln in stdout.splitlines() if "stages:" in ln), "")
    return {name: float(s) for name, s in re.findall(r"(\w+) ([\d.]+) s", line.split("stages:")[-1])}


def count_programs() -> dict:
    """New programs per input (see the module docstring): `{"photo_k": n, ..., "frames_L": n}`."""
    import cv2
    import jax
    import numpy as np

    from fmocap_jax import load_smplx
    from fmocap_jax.body.synthetic import default_model_path
    from fmocap_jax.pipeline.demo_clip import write_demo_clip
    from fmocap_jax.pipeline.openpose import write_openpose_frame
    from fmocap_jax.pipeline.progress import CompileCount
    from fmocap_jax.pipeline.run import RunOptions, run_pipeline
    from fmocap_jax.pipeline.sources import open_source

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    model = load_smplx(default_model_path())
    new, names = {}, {}
    with tempfile.TemporaryDirectory(prefix="bench_programs_") as tmp:
        tmp = Path(tmp)
        clip = write_demo_clip(tmp / "clip", model, num_frames=30, size=(240, 320))
        frames = [f.image for f in open_source(clip.video).frames()]

        def run(name: str, images: list[np.ndarray], people: list[list[np.ndarray]] | None) -> None:
            """`people`: OpenPose keypoints per image; None: MediaPipe finds them."""
            folder, keypoints = tmp / name / "images", tmp / name / "keypoints"
            folder.mkdir(parents=True)
            keypoints.mkdir()
            for i, image in enumerate(images):
                cv2.imwrite(str(folder / f"f{i:04d}.png"), image)
                if people is not None:
                    write_openpose_frame(keypoints / f"f{i:04d}_keypoints.json", people[i])
            options = (RunOptions(keypoints=keypoints, progress=False) if people is not None
                       else RunOptions(detector="mediapipe", progress=False))
            with CompileCount() as count:
                run_pipeline(folder, tmp / name / "out", options, model=model)
            built = count.compiled + count.loaded
            found = json.loads((tmp / name / "out" / "summary.json").read_text())["frames"][0]["people"]
            new[name] = sum(built.values())
            print(f"{name}: {len(found)} people in its first frame, {new[name]} new programs {dict(built)}", flush=True)

        for k in range(1, 9):  # k people side by side
            shifted = [clip.detections[0] + np.array([320.0 * i, 0.0, 0.0]) for i in range(k)]
            run(f"photo_{k}", [np.concatenate([frames[0]] * k, axis=1)], [shifted])
        for length in (1, 5, 8, 13, 30):
            run(f"frames_{length}", [frames[i % 30] for i in range(length)],
                [[clip.detections[i % 30]] for i in range(length)])
        from skimage import data

        astronaut = np.ascontiguousarray(data.astronaut()[:, :, ::-1])
        for k in (1, 2, 3, 4, 5, 6, 8):  # MediaPipe's landmarks as the modules: their own batch buckets
            run(f"mediapipe_{k}", [np.concatenate([astronaut] * k, axis=1)], None)
    return new


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mode", choices=("copy-paste", "optimize"), default="copy-paste")
    parser.add_argument("--programs", action="store_true", help="count the programs built per input instead")
    args = parser.parse_args()
    if args.programs:
        new = count_programs()
        print(json.dumps({"new_programs": new, "after_the_first_input": sum(new.values()) - new["photo_1"]}))
        return
    import cv2
    from skimage import data

    from fmocap_jax.body.synthetic import default_model_path

    model = default_model_path()
    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        tmp = Path(tmp)
        photo = tmp / "astronaut.png"
        cv2.imwrite(str(photo), data.astronaut()[:, :, ::-1])
        env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "FMOCAP_NO_COMPILE_CACHE")}
        env["FMOCAP_CACHE"] = str(tmp / "cache")
        xla = tmp / "cache" / "xla"

        def run(name: str) -> tuple[float, float, str]:
            return _timed([sys.executable, "-m", "fmocap_jax.cli", "run", str(photo), "--out", str(tmp / name),
                           "--quiet", "--mode", args.mode, "--smplx-model", str(model)], env)

        first_s, first_cpu, _ = run("first")
        entries_first, _ = _entries(xla)
        second_s, second_cpu, second_out = run("second")
        entries, size_mb = _entries(xla)
        imports_s, imports_cpu, _ = _timed([sys.executable, "-c", IMPORTS], env)
    result = {"first_s": round(first_s, 2), "second_s": round(second_s, 2), "ratio": round(second_s / first_s, 3),
              "first_cpu_s": round(first_cpu, 2), "second_cpu_s": round(second_cpu, 2),
              "cpu_ratio": round(second_cpu / first_cpu, 3), "imports_s": round(imports_s, 2),
              "imports_cpu_s": round(imports_cpu, 2), "cache_entries": entries,
              "entries_added_by_second": entries - entries_first, "cache_mb": round(size_mb, 1),
              "second_stages": _stages(second_out), "mode": args.mode}
    print(f"first run {first_s:.1f} s ({first_cpu:.1f} s CPU), second {second_s:.1f} s ({second_cpu:.1f} s CPU): "
          f"{second_s / first_s:.0%} of the first (CPU {second_cpu / first_cpu:.0%}); imports alone {imports_s:.1f} s")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
