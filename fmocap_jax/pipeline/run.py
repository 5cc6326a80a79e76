"""`fmocap run`: images or a video in, per-track whole-body SMPL-X motion out.

Per chunk of `RunOptions.chunk` frames (streamed: only one chunk's images are in memory):

    decode -> detect (OpenPose JSON, MediaPipe, or none) -> regress (body + hand modules,
    `modules.py`) -> integrate (copy-and-paste or the optimisation, `integrate.py`) -> write one
    record per frame (`records.py`, atomic)

then, over the records: link people into tracks (`tracking.py`), smooth each track (optional,
paper section 4.1), write the per-track motion, BVH, meshes and FrankMocap-style pickles
(`exports.py`), `summary.json`, and optionally render the meshes over the frames (a second pass
over the input, `overlay.py`; a render that fails is recorded in `summary.json` and in the report's
`problems`, the other outputs stay).

Progress goes to stderr stage by stage (`progress.py`). Ctrl-C stops the run at once, or at its next
step where the interrupt landed in a callback that swallows it (`progress.InterruptGuard`); the
finished frames' records stay, so `--resume` continues.

Chunks start at multiples of `chunk`, so a resumed run (`--resume`) recomputes the chunk it was
stopped in with the same batches as an uninterrupted run and produces the same outputs. (With
MediaPipe on a video, the detector's following of people and the fits' warm starts begin afresh at
the resumed chunk, so its first frames can differ slightly from an uninterrupted run's.)

Decoding and detection run one chunk ahead in a thread (`ahead.py`). On a video whose detector
follows people (`Detection.follows`), the optimisation runs frame by frame, each followed person
warm-started from its previous frame's fit (`_fit_frame_by_frame`); otherwise a chunk's people are
one batch.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..files.atomic_files import atomic_write_json
from ..body.body_model import SmplxModel, SmplxParams, load_smplx
from ..body.skeleton import HAND_ORDER
from ..errors import FmocapError
from ..geometry.camera import CropInfo, body_camera_for_crop
from ..integration.copy_paste import WholeBody
from ..integration.keypoints import OPENPOSE_BODY25_HANDS, KeypointSet
from ..integration.optimize import FitConfig
from .ahead import DetectedChunk, detected_chunks
from .detection import Detection
from .exports import OutputOptions, RunFacts, finalize_run
from .integrate import IntegrationResult, fit_weights, integrate_people, observation_of, robust_schedule
from .modules import NetworkRegressors, PersonPrediction
from .progress import InterruptGuard, RunProgress
from .records import PARAM_FIELDS, FrameRecord, ModuleOutputs, read_frame_record, record_path, write_frame_record
from .sources import Frame, open_source

__all__ = ["AUTO_MODES", "MODES", "DETECTORS", "EXPORTS", "STAGES", "ChunkFit", "FitCarry", "RunOptions", "RunPlan", "RunReport",
           "StageSeconds", "check_out_dir", "fit_chunk", "load_regressors", "module_sources", "plan_run", "poor_fit",
           "print_notes", "resolve_detector", "run_pipeline", "write_records"]

MODES = ("auto", "copy-paste", "optimize")
"""`--mode`: `auto` (the default) resolves in `plan_run` to `AUTO_MODES`' mode for what predicts the
bodies; `copy-paste` (paper eq. 7-8) and `optimize` (eq. 9) as asked."""
AUTO_MODES = {"frankmocap_network": "copy-paste", "simulated": "copy-paste", "mediapipe_landmarks": "optimize",
              "mean_pose": "optimize"}
"""`--mode auto` by body source (`module_sources`): a network's prediction is pasted as the paper does
(its own 2D alignment came with it); MediaPipe's landmarks are only bone directions, whose pasted
body misses its keypoints (measured on a group photo: 14-40 px, 3.8-10.3% of the box heights), so
they are fitted; the mean pose is always fitted. A body source not listed: copy-paste."""
DETECTORS = ("auto", "openpose", "mediapipe", "none")
DEFAULT_DETECTION_CONFIDENCE = 0.3
"""MediaPipe's person-detection threshold by default (zidane.jpg's man on the right scores 0.38)."""
EXPORTS = ("obj", "glb", "bvh", "pkl")
UNTRAINED_NOTE = ("no {what} weights given: the {what} module is untrained, so each person starts from the "
                  "mean pose and is fitted to the keypoints (paper section 3.4)")
LANDMARK_NOTE = ("no {what} weights given: MediaPipe's 3D landmarks stand in for the {what} module "
                 "(FrankMocap's networks need their licensed weights)")
POOR_FIT_SHARE = 0.05
"""A person whose final mean reprojection error exceeds this share of its body box's height is
flagged in `summary.json` (`poor_fit`) and warned about once per run."""
WRITE_TIMES = "write_s.json"
"""`DIR/frames/write_s.json`: each frame's record-writing seconds by frame index (a record cannot
hold the time it takes to write itself); `summary.json` gives them as `timings_s["write"]`."""


class StageSeconds(NamedTuple):
    """Wall time of each per-frame stage, seconds (the fields are `STAGES`)."""

    decode: float = 0.0
    detect: float = 0.0
    regress: float = 0.0
    integrate: float = 0.0
    write: float = 0.0

    def plus(self, other: StageSeconds) -> StageSeconds:
        """Stage by stage, `self + other`."""
        return StageSeconds(*(a + b for a, b in zip(self, other)))

    def minus(self, other: StageSeconds) -> StageSeconds:
        """Stage by stage, `self - other`."""
        return StageSeconds(*(a - b for a, b in zip(self, other)))


STAGES = StageSeconds._fields
"""The per-frame stages in order: decode, detect, regress, integrate, write (each record's
`timings_s`, `RunReport.seconds`)."""


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """What `run_pipeline` does (the `fmocap run` options)."""

    mode: str = "auto"
    """`auto` (`AUTO_MODES`: fit unless FrankMocap's body network ran), `copy-paste` or `optimize`."""
    detector: str = "auto"
    """`auto`: `openpose` where `keypoints` is given, else `mediapipe` where it imports (else a
    one-line error naming the options); or `openpose`, `mediapipe`, `none`."""
    keypoints: Path | None = None
    """OpenPose JSON folder (`--detector openpose`)."""
    detection_confidence: float = DEFAULT_DETECTION_CONFIDENCE
    """MediaPipe's person and hand detection threshold, 0..1 (`--detector mediapipe`)."""
    smplx_model: Path | None = None
    """SMPL-X model file; None: the embedded synthetic model."""
    body_checkpoint: Path | None = None
    hand_checkpoint: Path | None = None
    hand_mean: Path | None = None
    """`mean_mano_params.pkl`, for FrankMocap's `.pth` hand checkpoint."""
    fast_hand_boxes: bool = False
    """Hand boxes from the body module's hand joints (FrankMocap's fast mode)."""
    smooth: bool = False
    render: str | None = None
    """None, "mp4" or "png"."""
    side_view: bool = True
    render_keypoints: bool = False
    """With `render`: also draw each person's detected keypoints and fitted joints."""
    exports: tuple[str, ...] = ()
    """A subset of `EXPORTS`."""
    extra_joint_regressor: Path | None = None
    """FrankMocap's `J_regressor_extra_smplx.npy` for the pkl's 49 joints (`--export pkl`); None:
    our approximation (`body.spin_joints.default_extra_regressor`)."""
    max_people: int | None = None
    resume: bool = False
    chunk: int = 8
    """Frames decoded, regressed and integrated together."""
    hand_pose_dims: int = 6
    """Finger coordinates fitted per hand (`FitConfig.hand_pose_dims`)."""
    progress: bool = True

    def check(self) -> None:
        """Raise `FmocapError` (one line) for an inconsistent set of options."""
        if self.mode not in MODES:
            raise FmocapError(f"--mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.detector not in DETECTORS:
            raise FmocapError(f"--detector must be one of {', '.join(DETECTORS)}, got {self.detector!r}")
        if not 0.0 < self.detection_confidence <= 1.0:
            raise FmocapError(f"--detection-confidence must be in (0, 1], got {self.detection_confidence}")
        if self.render_keypoints and self.render is None:
            raise FmocapError("--render-keypoints draws on the render: add --render png or --render mp4")
        if self.detector == "openpose" and self.keypoints is None:
            raise FmocapError("--detector openpose needs --keypoints DIR (OpenPose JSON files, one per frame)")
        if self.detector not in ("openpose", "auto") and self.keypoints is not None:
            raise FmocapError(f"--keypoints is for --detector openpose, not {self.detector}")
        if self.detector == "none" and self.body_checkpoint is None:
            raise FmocapError("--detector none needs --body-checkpoint (the boxes then come from nothing but "
                              "the whole image and the body module)")
        if self.detector == "none" and self.mode == "optimize":
            raise FmocapError("--mode optimize fits to keypoints: use --detector openpose or mediapipe")
        if self.fast_hand_boxes and self.body_checkpoint is None:
            raise FmocapError("--fast-hand-boxes projects the body module's hands: it needs --body-checkpoint")
        bad = sorted(set(self.exports) - set(EXPORTS))
        if bad:
            raise FmocapError(f"--export takes {','.join(EXPORTS)}; unknown: {','.join(bad)}")
        if self.extra_joint_regressor is not None and "pkl" not in self.exports:
            raise FmocapError("--extra-joint-regressor is for --export pkl")
        if self.render not in (None, "mp4", "png"):
            raise FmocapError(f"--render must be mp4 or png, got {self.render!r}")
        if self.max_people is not None and self.max_people < 1:
            raise FmocapError(f"--max-people must be at least 1, got {self.max_people}")
        if self.chunk < 1:
            raise FmocapError(f"--chunk must be at least 1, got {self.chunk}")
        if not 0 <= self.hand_pose_dims <= 45:
            raise FmocapError(f"--hand-pose-dims must be in 0..45, got {self.hand_pose_dims}")

    def output_options(self) -> OutputOptions:
        """Which outputs the run writes besides each track's motion (`exports.finalize_run`)."""
        return OutputOptions(exports=self.exports, smooth=self.smooth, render=self.render, side_view=self.side_view,
                             render_keypoints=self.render_keypoints, extra_joint_regressor=self.extra_joint_regressor)

    def fingerprint(self, input_path: Path) -> dict:
        """The options that decide the per-frame records (a resumed run must match them)."""
        keys = ("mode", "detector", "keypoints", "smplx_model", "body_checkpoint", "hand_checkpoint", "hand_mean",
                "fast_hand_boxes", "max_people", "chunk", "hand_pose_dims", "detection_confidence")
        fp = {k: (None if getattr(self, k) is None else str(getattr(self, k))) for k in keys}
        fp["input"] = str(Path(input_path).resolve())
        return fp


@dataclasses.dataclass
class RunReport:
    """What a run did."""

    out_dir: Path
    num_frames: int
    frames_resumed: int
    """Frames found finished and skipped (`--resume`)."""
    seconds: dict[str, float]
    """Wall time per stage (`STAGES`), this run's frames only."""
    output_seconds: dict[str, float]
    """Wall time of the stages after the frames: `export` (tracks, BVH, meshes, pickles) and
    `render` (when asked)."""
    frames_per_second: float
    """Frames processed by this run / the wall time of its per-frame stages (compiling included;
    decoding and detection overlap the rest, `ahead.py`)."""
    steady_frames_per_second: float
    """An estimate of the same without the first chunk (which compiles the programs): the later
    frames over the longest of their wall time and either side's busy time (the detection thread
    works ahead while the first chunk compiles, so wall time alone would flatter); equal to
    `frames_per_second` when there was only one chunk. A warm process's `frames_per_second` is
    the measured figure (`experiments/bench_real.py`)."""
    written: list[Path]
    notes: list[str]
    problems: list[str] = dataclasses.field(default_factory=list)
    """Outputs that failed while the rest was written (e.g. `render: ...`), one line each; also in
    `summary.json`. `fmocap run` then exits with code 3."""
    source: dict = dataclasses.field(default_factory=dict)
    """What the input held: `kind`, and for a video `frames_expected` (the container's count, or
    None) and `frames_decoded`; `summary.json`'s `source`."""


def short_video_note(expected: int | None, decoded: int) -> str | None:
    """The warning for a video whose container promises more frames than decode, or None."""
    if expected is None or decoded >= expected:
        return None
    return (f"the video ended early: its container says {expected} frames, {decoded} decoded "
            f"(truncated or damaged file?); the run covers those {decoded}")


def _read_write_times(out: Path) -> dict[int, float]:
    """The per-frame record-writing seconds of earlier runs into `out` (`WRITE_TIMES`), or {}."""
    try:
        data = json.loads((out / "frames" / WRITE_TIMES).read_text())
        return {int(k): float(v) for k, v in data.items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def resolve_detector(options: RunOptions) -> RunOptions:
    """The options with `detector="auto"` made concrete: `openpose` where `--keypoints` is given,
    else `mediapipe` where it imports; otherwise a one-line `FmocapError` naming the options."""
    if options.detector != "auto":
        return options
    if options.keypoints is not None:
        return dataclasses.replace(options, detector="openpose")
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        raise FmocapError("no detector: MediaPipe (the default) is not installed (see README: pip install "
                          "--no-deps mediapipe==0.10.14 and the project's `detect` extra); or give OpenPose's "
                          "keypoints with --keypoints DIR, or --detector none with --body-checkpoint") from None
    return dataclasses.replace(options, detector="mediapipe")


def load_regressors(options: RunOptions, model: SmplxModel) -> NetworkRegressors:
    """The modules `options` asks for: FrankMocap's networks from their checkpoints, else MediaPipe's
    landmarks (with the MediaPipe detector), else the mean pose / hand."""
    from ..regressors.frankmocap import load_frankmocap_body, load_frankmocap_hand

    body = load_frankmocap_body(options.body_checkpoint) if options.body_checkpoint is not None else None
    hand = (load_frankmocap_hand(options.hand_checkpoint, options.hand_mean)
            if options.hand_checkpoint is not None else None)
    return NetworkRegressors(model=model, body=body, hand=hand, fast_hand_boxes=options.fast_hand_boxes,
                             landmarks=options.detector == "mediapipe")


class RunDetector(NamedTuple):
    """The detector a run uses (`_make_detector`)."""

    detect: Callable[[Frame], list[Detection] | None]
    """A frame's detections, or None where it has no keypoints (no OpenPose file for it)."""
    keypoint_set: KeypointSet | None
    """What its detections' keypoints are; None: there are none (`--detector none`)."""
    close: Callable[[], dict[str, int]]
    """Close it; returns what it left out (MediaPipe's `people_rejected`: mostly unseen people;
    `hands_dropped`: hands that belonged to nobody), {} where nothing is counted."""


def _make_detector(options: RunOptions, num_frames: int | None, video: bool) -> RunDetector:
    """The detector `options.detector` names (not `auto`: `resolve_detector` first); `--detector
    none` gives each frame one detection, the whole image, without keypoints."""
    if options.detector == "openpose":
        from .openpose import OpenPoseFolder

        folder = OpenPoseFolder(options.keypoints, num_frames)
        return RunDetector(lambda f: folder.detections(f.index, f.name, f.image.shape), OPENPOSE_BODY25_HANDS, dict)
    if options.detector == "mediapipe":
        from ..integration.keypoints import MEDIAPIPE_HOLISTIC
        from .mediapipe_detector import MediaPipeDetector

        detector = MediaPipeDetector(static_image_mode=not video, max_people=options.max_people,
                                     min_detection_confidence=options.detection_confidence)

        def close() -> dict[str, int]:
            counts = dict(detector.counts)
            detector.close()
            return counts

        return RunDetector(lambda f: detector(f.image), MEDIAPIPE_HOLISTIC, close)
    k = OPENPOSE_BODY25_HANDS.num_keypoints

    def whole_image(f: Frame) -> list[Detection]:
        h, w = f.image.shape[:2]
        return [Detection(np.zeros((k, 3)), OPENPOSE_BODY25_HANDS, np.array([0.0, 0.0, w, h]), (None, None))]

    return RunDetector(whole_image, None, dict)


def module_sources(regressors) -> dict[str, str]:
    """`{"body": ..., "hands": ...}`: what predicts the bodies and the hands (`summary.json`'s
    `modules`): the regressors' `body_source` / `hand_source`, or for an object with only
    `body_trained` / `hand_trained`, `frankmocap_network` or the mean."""
    body = getattr(regressors, "body_source", None)
    hands = getattr(regressors, "hand_source", None)
    return {"body": body or ("frankmocap_network" if regressors.body_trained else "mean_pose"),
            "hands": hands or ("frankmocap_network" if regressors.hand_trained else "mean_hand")}


class RunPlan(NamedTuple):
    """How a run regresses and integrates, decided once from its options, its modules and its
    detector (`plan_run`); `fmocap run` and `fmocap live` alike."""

    mode: str
    """`copy-paste` or `optimize`: the options' mode, `auto` resolved (`AUTO_MODES`; copy-paste
    without keypoints), except that copy-and-paste without body weights (which would paste the mean
    pose) becomes `optimize`."""
    keypoint_set: KeypointSet | None
    """The detections' keypoints; None: there are none (`--detector none`)."""
    config: FitConfig | None
    """The optimisation's settings, its weights and robust schedule following what predicts the
    bodies and hands (`integrate.fit_weights`, `integrate.robust_schedule`); None without keypoints."""
    modules: dict[str, str]
    """What predicts the bodies and the hands (`module_sources`)."""
    notes: tuple[str, ...]
    """What the user is told about the plan, one line each (untrained or stand-in modules, the mode
    switch): printed as `fmocap: note: ...`, kept in `summary.json`."""


def plan_run(options: RunOptions, regressors, keypoint_set: KeypointSet | None) -> RunPlan:
    """The plan of a run with `options`, `regressors` (`module_sources` reads what they are) and a
    detector giving `keypoint_set` (None: none)."""
    modules = module_sources(regressors)
    notes = []
    for what, key, mean in (("body regressor", "body", "mean_pose"), ("hand regressor", "hands", "mean_hand")):
        if modules[key] == mean:
            notes.append(UNTRAINED_NOTE.format(what=what))
        elif modules[key] == "mediapipe_landmarks":
            notes.append(LANDMARK_NOTE.format(what=what))
    mode = options.mode
    if mode == "auto":
        mode = AUTO_MODES.get(modules["body"], "copy-paste") if keypoint_set is not None else "copy-paste"
        notes.append(f"--mode auto: {mode}" + (
            " (the paper's copy-and-paste of the networks' outputs)" if mode == "copy-paste" else
            " (the body is fitted to the keypoints: without FrankMocap's body network nothing else aligns it)"))
    elif mode == "copy-paste" and modules["body"] == "mean_pose":
        mode = "optimize"
        notes.append("--mode copy-paste without body weights would paste the mean pose: fitting instead (optimize)")
    config = None
    if keypoint_set is not None:
        config = FitConfig(weights=fit_weights(modules["body"], modules["hands"]), keypoints=keypoint_set,
                           hand_pose_dims=options.hand_pose_dims, robust_schedule=robust_schedule(modules["body"]))
    return RunPlan(mode, keypoint_set, config, modules, tuple(notes))


def print_notes(notes: Sequence[str]) -> None:
    """Each note to stderr as `fmocap: note: ...`."""
    for note in notes:
        print(f"fmocap: note: {note}", file=sys.stderr)


def check_out_dir(out: Path, fingerprint: dict, resume: bool) -> None:
    """Refuse (`FmocapError`) a folder holding a previous run's records unless `resume`, and a resume
    with another `fingerprint` (options and input) than the run's `run.json`."""
    run_file = out / "run.json"
    has_records = (out / "frames").is_dir() and any((out / "frames").glob("*.npz"))
    if has_records and not resume:
        raise FmocapError(f"{out} holds a previous run: pass --resume to continue it, or choose another --out")
    if resume and run_file.is_file():
        try:
            previous = json.loads(run_file.read_text())
        except (OSError, ValueError):
            previous = None
        if previous != fingerprint:
            raise FmocapError(f"{out} was made with other options or input than these; --resume needs the same ones")


def _done_prefix(out: Path, chunk: int) -> int:
    """Frames finished by an earlier run: the leading run of readable records, rounded down to a chunk."""
    done = 0
    while read_frame_record(record_path(out, done)) is not None:
        done += 1
    return done - done % chunk


def _person_arrays(people: Sequence[dict], k: int, model: SmplxModel) -> dict[str, np.ndarray]:
    """Stack the per-person arrays of a frame (leading axis P, possibly 0)."""
    template = {
        "keypoints": np.zeros((k, 3), np.float32), "body_box": np.zeros(4), "hand_boxes": np.full((2, 4), np.nan),
        "camera": np.zeros(3, np.float32), "crop_scale": np.zeros((), np.float64), "crop_top_left": np.zeros(2),
        "hands_used": np.zeros(2, bool), "reproj_px": np.zeros(()),
    }
    for name, value in SmplxParams.zeros(model)._asdict().items():
        template[name] = np.zeros(value.shape, np.float32)
    template.update(ModuleOutputs.missing()._asdict())
    return {key: np.stack([np.asarray(p[key], value.dtype) for p in people]) if people
            else np.zeros((0, *value.shape), value.dtype) for key, value in template.items()}


def _box_list(box: np.ndarray | None) -> list[float] | None:
    return None if box is None else [round(float(v), 3) for v in box]


class FramesFitted(NamedTuple):
    """What the per-frame stages of a run did (`_fit_frames`)."""

    frames: int
    """Frames processed by this run (after those resumed)."""
    people: int
    """People fitted in them."""
    seconds: StageSeconds
    """Wall time per stage over these frames."""
    wall_s: float
    """Wall time of the per-frame stages (decoding and detection overlap the rest, `ahead.py`)."""
    first_chunk_frames: int
    """The first chunk's frames (which compile the programs)."""
    first_chunk_s: float
    """Wall time from the start to the first chunk's records written."""
    later_seconds: StageSeconds
    """The stages' seconds after the first chunk (all of `seconds` when there was none)."""
    write_times: dict[int, float]
    """Each finished frame's record-writing seconds by frame index, earlier runs' included."""


def run_pipeline(
    input_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    options: RunOptions = RunOptions(),
    *,
    regressors=None,
    model: SmplxModel | None = None,
) -> RunReport:
    """Run the whole pipeline (see the module docstring).

    Args:
      input_path: an image, a folder of images, or a video file.
      out_dir: the output folder (created); see README "Outputs" for its layout.
      options: the run's options.
      regressors: an object with `predict(frames) -> per frame, per detection, PersonPrediction or
        None`, `body_trained` and `hand_trained` (default: `NetworkRegressors` from the options'
        checkpoints). The demo passes simulated regressors here.
      model: the body model (default: loaded from `options.smplx_model`).
    Returns:
      A `RunReport`.
    Raises:
      FmocapError: bad input (one line, naming the file).
    """
    options.check()
    options = resolve_detector(options)
    input_path, out = Path(input_path), Path(out_dir)
    source = open_source(input_path)
    model = load_smplx(options.smplx_model) if model is None else model
    _check_extra_joint_regressor(options, model)
    regressors = load_regressors(options, model) if regressors is None else regressors
    detector = _make_detector(options, source.num_frames, source.kind == "video")
    plan = plan_run(options, regressors, detector.keypoint_set)
    print_notes(plan.notes)
    start = _open_out_dir(out, options, input_path)
    with InterruptGuard() as guard:
        progress = RunProgress(options.progress, check=guard.check)
        try:
            try:
                fitted = _fit_frames(source.frames(start), start, source.num_frames, detector, model=model,
                                     regressors=regressors, plan=plan, options=options, out=out, progress=progress)
            finally:
                detector_counts = detector.close()
            source_info = _source_info(source, start + fitted.frames)
            notes = plan.notes + _after_the_frames(source, start + fitted.frames, fitted, options, progress)
            facts = RunFacts(input_path=input_path, mode=plan.mode, detector=options.detector,
                             keypoint_set=plan.keypoint_set, fps=source.fps, modules=plan.modules, source=source_info,
                             detector_counts=detector_counts, notes=notes, write_times=fitted.write_times)
            outputs = finalize_run(out, model, facts, options.output_options(), progress)
        finally:
            progress.close()
    rate, steady = _frame_rates(fitted)
    return RunReport(out_dir=out, num_frames=start + fitted.frames, frames_resumed=start,
                     seconds=fitted.seconds._asdict(), output_seconds=outputs.seconds, frames_per_second=rate,
                     steady_frames_per_second=steady, written=outputs.written, notes=list(notes),
                     problems=outputs.problems, source=source_info)


def _check_extra_joint_regressor(options: RunOptions, model: SmplxModel) -> None:
    """Load `--extra-joint-regressor` once, so that a bad file fails now, not after the frames."""
    if options.extra_joint_regressor is not None:
        from ..body.spin_joints import load_extra_regressor

        load_extra_regressor(options.extra_joint_regressor, model.num_vertices)


def _open_out_dir(out: Path, options: RunOptions, input_path: Path) -> int:
    """Create the run folder, refuse it where `check_out_dir` does, write its `run.json`; returns
    the frame to start at (after the finished chunks with `--resume`, else 0)."""
    fingerprint = options.fingerprint(input_path)
    out.mkdir(parents=True, exist_ok=True)
    check_out_dir(out, fingerprint, options.resume)
    atomic_write_json(out / "run.json", fingerprint)
    return _done_prefix(out, options.chunk) if options.resume else 0


def _fit_frames(frames: Iterable[Frame], start: int, num_frames: int | None, detector: RunDetector, *,
                model: SmplxModel, regressors, plan: RunPlan, options: RunOptions, out: Path,
                progress: RunProgress) -> FramesFitted:
    """Decode, detect (a chunk ahead, `ahead.py`), regress, integrate and write the records of
    `frames` (the source's from `start`, of `num_frames` or an unknown count), chunk by chunk."""
    seconds = StageSeconds()
    at_first_chunk = None  # the stages' seconds when the first chunk was written
    write_times = _read_write_times(out) if options.resume else {}
    processed, first_chunk = 0, (0, 0.0)
    carry = FitCarry()
    progress.begin("frames", num_frames, "frames", first_step="first chunk", start=start,
                   detail=(f"resumed at frame {start}; " if start else "") + f"chunks of {options.chunk}")
    started = time.perf_counter()
    for detected in detected_chunks(frames, detector.detect, options.chunk, options.max_people):
        fit = fit_chunk(detected, model, regressors, plan, carry, progress)
        carry = fit.carry
        chunk_write_times = write_records(out, fit.records)
        seconds = seconds.plus(fit.seconds._replace(write=sum(chunk_write_times.values())))
        write_times.update(chunk_write_times)
        atomic_write_json(out / "frames" / WRITE_TIMES, {str(i): round(v, 6) for i, v in sorted(write_times.items())})
        if not processed:
            first_chunk, at_first_chunk = (len(detected.frames), time.perf_counter() - started), seconds
        processed += len(detected.frames)
        progress.advance(start + processed)
    wall_s = time.perf_counter() - started
    progress.end()
    later = seconds if at_first_chunk is None else seconds.minus(at_first_chunk)
    return FramesFitted(processed, carry.people, seconds, wall_s, *first_chunk, later, write_times)


def _source_info(source, frames_decoded: int) -> dict:
    """What the input held (`RunReport.source`)."""
    if source.kind != "video":
        return {"kind": source.kind}
    return {"kind": source.kind, "frames_expected": source.num_frames, "frames_decoded": frames_decoded}


def _after_the_frames(source, frames_decoded: int, fitted: FramesFitted, options: RunOptions,
                      progress: RunProgress) -> tuple[str, ...]:
    """The warnings once the frames are done, each also a note of the run: a video that ended
    before its container's count, and nobody found in any frame."""
    found = []
    if source.kind == "video":
        found.append(short_video_note(source.num_frames, frames_decoded))
    if not fitted.people and fitted.frames:
        found.append(f"nobody was found in any of the {fitted.frames} frames"
                     + (f" (MediaPipe at --detection-confidence {options.detection_confidence}: a lower "
                        "value such as 0.3 finds more people)" if options.detector == "mediapipe" else ""))
    notes = tuple(note for note in found if note is not None)
    for note in notes:
        progress.close()
        warnings.warn(note, stacklevel=3)
    return notes


def _frame_rates(fitted: FramesFitted) -> tuple[float, float]:
    """`RunReport`'s `frames_per_second` and `steady_frames_per_second`."""
    rate = fitted.frames / fitted.wall_s if fitted.wall_s > 0 else 0.0
    later_frames = fitted.frames - fitted.first_chunk_frames
    later = fitted.later_seconds
    later_time = max(fitted.wall_s - fitted.first_chunk_s, later.decode + later.detect,
                     later.regress + later.integrate + later.write)
    return rate, (later_frames / later_time if later_frames and later_time > 0 else rate)


def poor_fit(reproj_px: float | None, body_box) -> bool:
    """Whether a final reprojection error exceeds `POOR_FIT_SHARE` of the body box's height."""
    return reproj_px is not None and reproj_px > POOR_FIT_SHARE * max(float(body_box[3]), 1.0)


@dataclasses.dataclass(frozen=True)
class FitCarry:
    """What fitting one chunk hands to the next (`fit_chunk`): counts over the run so far and the
    followed people's warm starts."""

    people: int = 0
    """People fitted so far."""
    poor_fits: int = 0
    """Of them, those whose fit is poor (`poor_fit`); the first one is warned about."""
    warm_starts: Mapping[int, tuple[WholeBody, CropInfo]] = dataclasses.field(default_factory=dict)
    """`Detection.follows` id -> that person's fit and body crop in the last frame fitted, for the
    people the detector follows (video mode) whose fit there was not poor."""


class ChunkFit(NamedTuple):
    """One chunk regressed and integrated (`fit_chunk`)."""

    records: list[FrameRecord]
    """Each frame's record, in memory (`write_records` writes them)."""
    seconds: StageSeconds
    """The chunk's seconds: decode and detect (the detected chunk's), regress and integrate (`write` 0)."""
    carry: FitCarry
    """For the next chunk."""


_Person = tuple[int, Detection, PersonPrediction]
"""A chunk's person: `(frame in the chunk, detection, prediction)`."""


def _fit_frame_by_frame(model, people: Sequence[_Person], observations, config: FitConfig, num_frames: int,
                        warm_starts: Mapping[int, tuple[WholeBody, CropInfo]]
                        ) -> tuple[list[IntegrationResult], list[bool], dict[int, tuple[WholeBody, CropInfo]]]:
    """The optimisation one frame after another (each frame's people in one batch), each person the
    detector follows (`Detection.follows`) started from its own fit in the frame before, its camera
    moved into this frame's crop (`body_camera_for_crop`); others, and a person whose previous fit
    was poor (`poor_fit`), start from copy-and-paste as in the batched fit.

    Args:
      people: the chunk's people; observations: theirs.
      num_frames: the chunk's frames (a frame without people ends every warm start).
      warm_starts: follows id -> `(WholeBody, CropInfo)` in the frame before this chunk's first.
    Returns:
      The results in `people`'s order, per person whether it was warm-started, and the warm starts
      of the chunk's last frame.
    """
    results: list[IntegrationResult | None] = [None] * len(people)
    warm = [False] * len(people)
    for f in range(num_frames):
        rows = [i for i, (g, _, _) in enumerate(people) if g == f]
        starts = []
        for i in rows:
            _, det, pred = people[i]
            before = warm_starts.get(det.follows) if det.follows is not None else None
            if before is not None:
                whole_body, crop = before
                camera = np.asarray(body_camera_for_crop(whole_body.camera, crop, pred.body_crop), np.float32)
                before = whole_body._replace(camera=camera)
                warm[i] = True
            starts.append(before)
        fitted = integrate_people(model, "optimize", [people[i][2] for i in rows], [observations[i] for i in rows],
                                  config, starts=starts, batch_quantum=1) if rows else []
        warm_starts = {}
        for i, result in zip(rows, fitted):
            results[i] = result
            _, det, pred = people[i]
            if det.follows is not None and not poor_fit(result.reproj_px, det.body_box):
                warm_starts[det.follows] = (result.whole_body, pred.body_crop)
    return results, warm, dict(warm_starts)


def fit_chunk(detected: DetectedChunk, model: SmplxModel, regressors, plan: RunPlan, carry: FitCarry = FitCarry(),
              progress: RunProgress | None = None) -> ChunkFit:
    """Regress and integrate one detected chunk as `plan` says: each frame's record, in memory
    (`fmocap run` writes them; `fmocap live` shows them and writes them only with `--record`).

    Each person's meta holds `follows`: MediaPipe's id of the person it follows in video mode (else
    None); a person the detector follows is warm-started from its fit in `carry` (the chunk before)
    when the mode is `optimize`. The first poor fit of the run (`carry.poor_fits` 0) is warned
    about, after `progress` closes its line.
    """
    chunk, detections = detected.frames, detected.detections
    for frame, problem in zip(chunk, detected.problems):
        if problem is not None:
            warnings.warn(f"frame {frame.index} ({frame.name}): {problem}", stacklevel=2)
    t1 = time.perf_counter()
    predicted = regressors.predict(list(zip(chunk, detections)))
    t2 = time.perf_counter()
    people: list[_Person] = [
        (f, det, pred) for f, dets in enumerate(detections) for det, pred in zip(dets, predicted[f]) if pred is not None]
    observations = None
    if plan.config is not None:
        observations = [observation_of(det.keypoints, pred) for _, det, pred in people]
    warm, warm_starts = [False] * len(people), {}
    if plan.mode == "optimize" and any(det.follows is not None for _, det, _ in people):
        results, warm, warm_starts = _fit_frame_by_frame(model, people, observations, plan.config, len(chunk),
                                                         carry.warm_starts)
    else:
        results = integrate_people(model, plan.mode, [p for _, _, p in people], observations, plan.config)
    t3 = time.perf_counter()
    seconds = StageSeconds(decode=detected.decode_s, detect=detected.detect_s, regress=t2 - t1, integrate=t3 - t2)
    # the chunk's share per frame (a record cannot hold the time it takes to write it: `WRITE_TIMES`)
    timings = {stage: round(getattr(seconds, stage) / len(chunk), 5) for stage in STAGES if stage != "write"}
    per_frame: list[list[tuple[Detection, PersonPrediction, IntegrationResult, bool]]] = [[] for _ in chunk]
    for (f, det, pred), result, warm_start in zip(people, results, warm):
        per_frame[f].append((det, pred, result, warm_start))
    k = (plan.keypoint_set or OPENPOSE_BODY25_HANDS).num_keypoints
    records, poor_fits = [], carry.poor_fits
    for f, frame in enumerate(chunk):
        entries, meta_people = [], []
        for det, pred, result, warm_start in per_frame[f]:
            keypoints = det.keypoints if plan.config is not None else np.zeros((k, 3))
            entries.append(_person_entry(det, keypoints, pred, result))
            poor = poor_fit(result.reproj_px, det.body_box)
            if poor:
                if not poor_fits:
                    if progress is not None:
                        progress.close()
                    warnings.warn(f"frame {frame.index} ({frame.name}): a person's fit stays {result.reproj_px:.1f} px "
                                  f"from its keypoints, over {POOR_FIT_SHARE:.0%} of its box height "
                                  "(summary.json flags every such person with poor_fit)", stacklevel=2)
                poor_fits += 1
            meta_people.append(_person_meta(det, keypoints, pred, result, plan.mode, poor=poor,
                                            warm_start=warm_start))
        meta = {"index": frame.index, "name": frame.name,
                "image_size": None if frame.image is None else list(frame.image.shape[:2]),
                "problem": detected.problems[f], "people_skipped": len(detections[f]) - len(per_frame[f]),
                "timings_s": timings, "people": meta_people}
        records.append(FrameRecord(meta, _person_arrays(entries, k, model)))
    return ChunkFit(records, seconds, FitCarry(carry.people + len(people), poor_fits, warm_starts))


def _person_entry(det: Detection, keypoints: np.ndarray, pred: PersonPrediction,
                  result: IntegrationResult) -> dict[str, np.ndarray]:
    """One person's arrays of a frame record (`_person_arrays` stacks them), with `keypoints` (K, 3)
    (the detection's, or zeros where the detector gives none)."""
    wb = result.whole_body
    hand_boxes = np.array([b if b is not None else np.full(4, np.nan) for b in pred.hand_boxes])
    entry = {"keypoints": keypoints, "body_box": det.body_box, "hand_boxes": hand_boxes, "camera": wb.camera,
             "crop_scale": pred.body_crop.scale_ratio, "crop_top_left": pred.body_crop.top_left,
             "hands_used": wb.hands_used, "reproj_px": np.nan if result.reproj_px is None else result.reproj_px}
    entry.update({name: getattr(wb.params, name) for name in PARAM_FIELDS})
    entry.update((ModuleOutputs.missing() if pred.module_outputs is None else pred.module_outputs)._asdict())
    return entry


def _person_meta(det: Detection, keypoints: np.ndarray, pred: PersonPrediction, result: IntegrationResult,
                 mode: str, *, poor: bool, warm_start: bool) -> dict:
    """One person's entry in a frame record's meta (and `summary.json`): with `keypoints_seen` /
    `keypoints_total` (the record's (K, 3) `keypoints` of confidence > 0, and K) and `found_by`
    (`Detection.found_by`: where the detector found the person and each hand)."""
    return {
        "bbox": _box_list(det.body_box),
        "poor_fit": poor,
        "hand_boxes": {side: _box_list(b) for side, b in zip(HAND_ORDER, pred.hand_boxes)},
        "modules": [*pred.modules, "copy_and_paste" if mode == "copy-paste" else "optimization"],
        "reproj_px": None if result.reproj_px is None else round(result.reproj_px, 4),
        "reproj_px_init": None if result.reproj_px_init is None else round(result.reproj_px_init, 4),
        "warm_start": warm_start,
        "follows": det.follows,
        "keypoints_seen": int(np.count_nonzero(np.asarray(keypoints)[:, 2] > 0)),
        "keypoints_total": int(len(keypoints)),
        "found_by": dict(det.found_by),
    }


def write_records(out: Path, records: Sequence[FrameRecord]) -> dict[int, float]:
    """Write frame records into the run folder `out`; returns each record's writing seconds by
    frame index."""
    write_times = {}
    for record in records:
        started = time.perf_counter()
        write_frame_record(out, record)
        write_times[record.meta["index"]] = time.perf_counter() - started
    return write_times
