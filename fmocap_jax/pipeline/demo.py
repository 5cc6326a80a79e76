"""`fmocap demo` (`make demo`): the whole pipeline on a synthetic clip with known truth.

1. `pipeline.demo_clip.write_demo_clip`: a person waving and moving the fingers, rendered with the
   body model (the embedded synthetic one by default), with its truth and a simulated OpenPose
   detector (the true keypoints plus 2 px noise) -> `OUT/clip/`.
2. `fmocap run` on it three times, each writing the overlay video (`render.mp4`), the motion
   (`tracks/track_000.npz`), a BVH (`tracks/track_000.bvh`) and a few meshes:

   * `OUT/optimize_untrained/`: what `fmocap run` does without weights: untrained modules (mean
     pose, mean hands), fitted to the keypoints (paper section 3.4);
   * `OUT/copy_paste/` and `OUT/optimize/`: the paper's two integrations of module predictions.
     FrankMocap's weights are licensed and not shipped, so the modules are *simulated*
     (`pipeline.simulated.SimulatedRegressors`: the truth with the errors of a regressor: 15
     degrees per body joint, 30 at the wrists, 5 for the hands' orientations, 10 per finger joint).

3. A real photo nobody here made: scikit-image's `astronaut` (an upper-body portrait, shipped with
   a dependency) through `fmocap run` as a user without weights runs it (MediaPipe detecting, its 3D
   landmarks standing in for the modules, the optimisation) -> `OUT/astronaut/`, with the overlay
   and the detected keypoints drawn (`render/`); it prints who was found and how well the fit
   reprojects. Skipped with a note where MediaPipe is not installed.
4. An accuracy table against the truth (`pipeline.accuracy.track_accuracy`: body and hand joint
   errors in mm, 2D keypoint error in px, the fit's reprojection error) and each run's frames per
   second (the per-frame stages after the first chunk, which compiles the programs), also written
   to `OUT/accuracy.json`.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..files.atomic_files import atomic_write_json
from ..body.body_model import load_smplx
from .demo_clip import write_demo_clip
from .accuracy import track_accuracy
from .exports import read_track
from .modules import NetworkRegressors
from .run import RunOptions, run_pipeline
from .simulated import SimulatedRegressors

__all__ = ["DEMO_FRAMES", "DemoRow", "run_demo"]

DEMO_FRAMES = 48
MESH_FRAMES = 3
"""Meshes (.obj and .glb) written per run: the first, middle and last frame."""


class DemoRow(NamedTuple):
    """One run of the demo: its accuracy and speed."""

    name: str
    description: str
    body_mpjpe_mm: float
    hand_mpjpe_mm: float
    keypoints_px: float
    reproj_px: float
    """Mean over frames of the run's own `reproj_px` (its fit to the noisy detector keypoints)."""
    frames_per_second: float
    """After the first chunk (which compiles), `RunReport.steady_frames_per_second`."""


def _mean_reproj(summary_path: Path) -> float:
    summary = json.loads(summary_path.read_text())
    values = [p["reproj_px"] for f in summary["frames"] for p in f["people"] if p["reproj_px"] is not None]
    return float(np.mean(values)) if values else float("nan")


def _keep_few_meshes(out: Path, num_frames: int) -> None:
    keep = {f"_{i:012d}_" for i in np.linspace(0, num_frames - 1, MESH_FRAMES).astype(int)}
    for path in (out / "meshes").iterdir():
        if not any(k in path.name for k in keep):
            path.unlink()


def format_table(rows: list[DemoRow]) -> str:
    """The accuracy table as text."""
    header = f"{'run':<20} {'body mm':>8} {'hand mm':>8} {'2D px':>7} {'reproj px':>10} {'frames/s':>9}"
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r.name:<20} {r.body_mpjpe_mm:>8.1f} {r.hand_mpjpe_mm:>8.1f} {r.keypoints_px:>7.2f} "
                     f"{r.reproj_px:>10.2f} {r.frames_per_second:>9.2f}")
    return "\n".join(lines)


def run_demo(out_dir: str | Path = "demo_output", smplx_model: str | Path | None = None,
             num_frames: int = DEMO_FRAMES, progress: bool = True, real_photo: bool = True) -> list[DemoRow]:
    """Run the demo (module docstring) and print its table; returns the table's rows. `real_photo`:
    step 3 (the astronaut) too."""
    out = Path(out_dir)
    model = load_smplx(smplx_model)
    clip = write_demo_clip(out / "clip", model, num_frames=num_frames)
    truth = clip.truth
    simulated = SimulatedRegressors(truth.params, truth.camera, truth.crop)
    runs = [
        ("optimize_untrained", "no weights: mean pose fitted to the keypoints", "optimize", NetworkRegressors(model)),
        ("copy_paste", "simulated modules, copy-and-paste (eq. 7-8)", "copy-paste", simulated),
        ("optimize", "simulated modules, optimisation (eq. 9)", "optimize", simulated),
    ]
    rows = []
    for name, description, mode, regressors in runs:
        run_out = out / name
        print(f"fmocap demo: {name}: {description}", file=sys.stderr)
        shutil.rmtree(run_out, ignore_errors=True)  # the demo's own folder, remade each time
        options = RunOptions(mode=mode, detector="openpose", keypoints=clip.keypoints_dir, render="mp4",
                             exports=("bvh", "obj", "glb"), progress=progress)
        report = run_pipeline(clip.video, run_out, options, regressors=regressors, model=model)
        _keep_few_meshes(run_out, num_frames)
        accuracy = track_accuracy(model, read_track(run_out / "tracks" / "track_000.npz"), truth.params,
                                  truth.keypoints_image)
        rows.append(DemoRow(name, description, accuracy["body_mpjpe_mm"], accuracy["hand_mpjpe_mm"],
                            accuracy["keypoints_px"], _mean_reproj(run_out / "summary.json"),
                            report.steady_frames_per_second))
    found = run_real_photo(out / "astronaut", model, progress=progress) if real_photo else None
    print(format_table(rows))
    print("(frames/s: the pipeline without networks, as these modules are simulated or untrained; with both "
          "ResNet-50s see experiments/bench_pipeline.py)")
    if found is not None:
        print(found)
    atomic_write_json(out / "accuracy.json", [row._asdict() for row in rows])
    return rows


def run_real_photo(out: Path, model, progress: bool = True) -> str:
    """Step 3 of the module docstring; returns the line that says what was found."""
    import cv2
    from skimage import data

    try:
        import mediapipe  # noqa: F401
    except ImportError:
        return "real photo: skipped (MediaPipe is not installed; see README)"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    photo = out / "astronaut.png"
    cv2.imwrite(str(photo), cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR))
    print("fmocap demo: astronaut: a real photo (scikit-image), MediaPipe landmarks as the modules, optimised",
          file=sys.stderr)
    options = RunOptions(mode="optimize", detector="mediapipe", render="png", render_keypoints=True,
                         progress=progress)
    run_pipeline(photo, out / "run", options, model=model)
    summary = json.loads((out / "run" / "summary.json").read_text())
    people = summary["frames"][0]["people"]
    found = ", ".join(f"reprojection {p['reproj_px']:.1f} px ({p['reproj_px'] / p['bbox'][3]:.1%} of its box height)"
                      for p in people if p["reproj_px"] is not None)
    return (f"real photo (scikit-image's astronaut, {photo}): {len(people)} person(s) found"
            + (f": {found}" if found else "") + f"; overlay in {out / 'run' / 'render'}/")
