"""The same photo through `fmocap run` twice, each in a fresh process, with a fresh compile cache.

Command:   .venv/bin/python experiments/bench_startup.py [--mode copy-paste]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU).
Runtime:   about 1-3 minutes (the first run compiles every program).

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

Goal: the second run at most 25% of the first.

Last line: one JSON object with keys `first_s`, `second_s`, `ratio` (second / first, wall),
`first_cpu_s`, `second_cpu_s`, `cpu_ratio`, `imports_s`, `cache_entries`, `entries_added_by_second`,
`cache_mb`, `second_stages` (the second run's stage seconds), `mode`.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mode", choices=("copy-paste", "optimize"), default="copy-paste")
    args = parser.parse_args()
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
