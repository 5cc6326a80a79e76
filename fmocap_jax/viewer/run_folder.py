"""A finished run folder read for `fmocap view`: what is there, checked, as plain numpy and dicts.

Pure helpers (numpy only; no viser, no jax): `open_run_folder` reads and checks a folder written by
`fmocap run` (or `fmocap live --record`) and says in one line (`FmocapError`) what keeps it from
being shown; the rest turns its contents into what the page shows over time: who is in each frame
(`RunFolder.people_at`), a few joint angles (`flexion_degrees`), per-track series for the plots
(`track_series`), which modules ran (`modules_markdown`) and the timeline's text (`status_line`).

Frames: "frame" below is a frame's position in the run (0..n-1), which is its record's `index`
and the `frame_index` of the tracks. Angles are in degrees, reprojection errors in image pixels.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FmocapError

__all__ = ["DEFAULT_FPS", "FLEXION_JOINTS", "TRACK_ARRAYS", "RunFolder", "TrackSeries", "flexion_degrees",
           "modules_markdown", "open_run_folder", "status_line", "track_series"]

DEFAULT_FPS = 30.0
"""Playback rate where the run does not say its source's (`exports.DEFAULT_FPS`, an image folder's)."""

FLEXION_JOINTS = {"left elbow": 18, "right elbow": 19, "left knee": 4, "right knee": 5}
"""SMPL-X joint index (`body.skeleton.JOINT_NAMES`) of each angle plotted; `body_pose` row = index - 1."""

TRACK_ARRAYS = ("frame_index", "camera", "crop_scale", "crop_top_left", "reproj_px", "global_orient", "body_pose",
                "jaw_pose", "leye_pose", "reye_pose", "left_hand_pose", "right_hand_pose", "betas", "expression")
"""What `fmocap view` needs of a `tracks/track_NNN.npz` (the SMPL-X fields are `records.PARAM_FIELDS`)."""

_SUMMARY_KEYS = ("input", "num_frames", "frames", "tracks")


@dataclass
class RunFolder:
    """A checked run folder (`open_run_folder`)."""

    path: Path
    summary: dict
    """`summary.json` as written by `exports.finalize_run`."""
    tracks: dict[int, dict[str, np.ndarray]]
    """Track id -> its `tracks/track_NNN.npz` arrays (leading axis: the track's frames, in order)."""
    input_path: Path
    fps: float
    image_sizes: list[tuple[int, int] | None]
    """Per frame (H, W) pixels, None for a frame that did not decode."""
    render_pngs: list[Path | None] = field(default_factory=list)
    """Per frame the `render/NNNNNN.png` the run drew (`--render png`), None where absent."""
    smplx_model: Path | None = None
    """The SMPL-X model file the run used (`run.json`), None: the embedded synthetic model."""

    @property
    def num_frames(self) -> int:
        return len(self.summary["frames"])

    @property
    def track_ids(self) -> list[int]:
        return sorted(self.tracks)

    def people_at(self, frame: int) -> list[tuple[int, int]]:
        """`(track id, row in that track's arrays)` of each person in `frame`, in the summary's order."""
        out = []
        for person in self.summary["frames"][frame]["people"]:
            t = person.get("track_id")
            if t is None or t not in self.tracks:
                continue
            rows = np.flatnonzero(self.tracks[t]["frame_index"] == frame)
            if len(rows):
                out.append((int(t), int(rows[0])))
        return out

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the first frame that has one (the scene's camera), (480, 640) if none does."""
        return next((s for s in self.image_sizes if s is not None), (480, 640))


def _one_line_older(path: Path, missing) -> FmocapError:
    return FmocapError(f"{path} lacks {', '.join(sorted(missing))}: written by an older fmocap_jax; "
                       f"run again into a new --out")


def _read_track(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise FmocapError(f"{path} is missing (summary.json lists its track)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as err:
        raise FmocapError(f"{path} cannot be read ({' '.join(str(err).split()) or type(err).__name__})") from None
    missing = set(TRACK_ARRAYS) - set(arrays)
    if missing:
        raise _one_line_older(path, missing)
    return arrays


def _check_records(out: Path, num_frames: int) -> None:
    from ..pipeline.records import read_frame_record, record_path  # numpy only

    for index in range(num_frames):
        path = record_path(out, index)
        if read_frame_record(path) is None:  # OlderRecordError (one line naming the file) goes through
            raise FmocapError(f"{path} is {'unreadable' if path.exists() else 'missing'}: the run's record of "
                              f"frame {index}")


def open_run_folder(path: str | Path, check_records: bool = True) -> RunFolder:
    """Read and check a finished run folder.

    Args:
      path: the run's `--out` folder.
      check_records: also read every `frames/NNNNNN.npz` record (each must be there and current).
    Raises:
      FmocapError: one line naming what is missing: the folder, `summary.json` (an unfinished run),
        a track file, a frame record, or what an older version's files lack.
    """
    out = Path(path)
    if not out.is_dir():
        raise FmocapError(f"{out}: no such run folder")
    summary_path = out / "summary.json"
    if not summary_path.is_file():
        raise FmocapError(f"{out} is unfinished: summary.json is missing (finish it with fmocap run --resume)")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FmocapError(f"{summary_path} cannot be read ({type(err).__name__}: {err})") from None
    missing = [k for k in _SUMMARY_KEYS if not isinstance(summary, dict) or k not in summary]
    if missing:
        raise _one_line_older(summary_path, missing)
    frames = summary["frames"]
    if any("people" not in f or any("track_id" not in p for p in f["people"]) for f in frames):
        raise _one_line_older(summary_path, ["frames' people's track_id"])
    tracks = {int(t["id"]): _read_track(out / "tracks" / f"track_{int(t['id']):03d}.npz") for t in summary["tracks"]}
    if check_records:
        _check_records(out, len(frames))
    run_info = {}
    if (out / "run.json").is_file():
        try:
            run_info = json.loads((out / "run.json").read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            run_info = {}
    fps = next((float(a["fps"]) for a in tracks.values() if "fps" in a and float(a["fps"]) > 0), DEFAULT_FPS)
    render = summary.get("render") or {}
    pngs = [None] * len(frames)
    if render.get("kind") == "png":
        folder = out / render.get("path", "render")
        pngs = [p if (p := folder / f"{int(f.get('index', i)):06d}.png").is_file() else None
                for i, f in enumerate(frames)]
    model = run_info.get("smplx_model")
    return RunFolder(path=out, summary=summary, tracks=tracks, input_path=Path(summary["input"]), fps=fps,
                     image_sizes=[tuple(f["image_size"]) if f.get("image_size") else None for f in frames],
                     render_pngs=pngs, smplx_model=Path(model) if model else None)


def flexion_degrees(body_pose: np.ndarray) -> dict[str, np.ndarray]:
    """Elbow and knee flexion per frame: the rotation angle of each joint relative to its parent.

    Args:
      body_pose: (T, 21, 3) SMPL-X body pose, axis-angle radians (joints 1..21).
    Returns:
      `FLEXION_JOINTS` name -> (T,) float64 degrees, the axis-angle magnitude (0 = the rest pose's
      straight limb; any axis, so a twist counts too).
    """
    pose = np.asarray(body_pose, np.float64).reshape(len(body_pose), 21, 3)
    return {name: np.degrees(np.linalg.norm(pose[:, j - 1], axis=-1)) for name, j in FLEXION_JOINTS.items()}


@dataclass
class TrackSeries:
    """One track's plotted series over its frames."""

    frames: np.ndarray
    """(T,) float64 frame indices (the plots' x)."""
    reproj_px: np.ndarray
    """(T,) the fit's reprojection error, pixels (NaN: none)."""
    angles: dict[str, np.ndarray]
    """`flexion_degrees` of the track."""


def track_series(track: dict[str, np.ndarray]) -> TrackSeries:
    """The plotted series of one track's arrays (`RunFolder.tracks[id]`)."""
    return TrackSeries(np.asarray(track["frame_index"], np.float64), np.asarray(track["reproj_px"], np.float64),
                       flexion_degrees(track["body_pose"]))


def modules_markdown(summary: dict, track_id: int) -> str:
    """Which modules ran for a track, as markdown: each module with the number of the track's frames
    it ran in, and the run's module sources (`summary["modules"]`)."""
    counts: Counter[str] = Counter()
    frames = 0
    for entry in summary["frames"]:
        for person in entry["people"]:
            if person.get("track_id") == track_id:
                frames += 1
                counts.update(person.get("modules") or [])
    lines = [f"**modules** ({frames} frame{'s' if frames != 1 else ''}):"]
    lines += [f"- `{name}`: {n}" for name, n in sorted(counts.items())] or ["- none recorded"]
    sources = summary.get("modules") or {}
    if sources:
        lines.append("sources: " + ", ".join(f"{k} {v}" for k, v in sources.items()))
    return "\n".join(lines)


def status_line(frame: int, num_frames: int, num_people: int) -> str:
    """The timeline's text: `frame i / n, k people` (i is the 0-based frame, n the number of frames)."""
    return f"frame {frame} / {num_frames}, {num_people} {'person' if num_people == 1 else 'people'}"
