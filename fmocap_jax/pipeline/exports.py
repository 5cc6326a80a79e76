"""The run's outputs, built from its per-frame records once every frame is done.

* tracks: people linked across frames (`tracking.link_tracks`, deterministic, so a resumed run
  links the same tracks);
* per track `tracks/track_{id:03d}.npz`: the motion over the track's frames (SMPL-X parameters,
  body camera and crop, the 127 joints in image pixels, the detections' keypoints and `seen`
  (T, K) bool: which of them the detector saw, confidence > 0), smoothed over time with the paper's
  kernel when asked (`smooth_whole_body`, rotations on SO(3); a track's missing frames get zero weight);
* `--export bvh`: `tracks/track_{id:03d}.bvh` (55 joints, the model's rest offsets, centimetres,
  y up); the weak-perspective camera has no depth, so the root moves in the image plane only,
  with the track's first frame at the origin's height and metres from the camera's scale;
* `--export obj,glb`: `meshes/{frame}_track{id:03d}.{obj,glb}`, in the BVH's frame (y up, metres,
  the root moved as the BVH moves it), for animation tools;
* `--export pkl`: `mocap/{frame}_prediction_result.pkl`, FrankMocap's per-frame pickle
  (`frankmocap_pkl.py`);
* `summary.json`; `--render`: `render.mp4` or `render/{i:06d}.png`, the meshes over each frame
  and a side view, each PNG at its frame's size, an MP4 at the first frame's size (other sizes
  letterboxed into it). The summary is written before the render and again after it with its
  `render` entry, so a render that fails or is stopped leaves every other output in place.
"""

from __future__ import annotations

import dataclasses
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..files.atomic_files import atomic_write, atomic_write_json
from ..body.body_model import SmplxModel, SmplxParams, smplx_forward, smplx_joints
from ..geometry.camera import UPRIGHT, CropInfo, body_camera_for_crop, body_camera_to_image, image_pixels_per_metre
from ..integration.copy_paste import WholeBody
from ..integration.keypoints import OPENPOSE_BODY25_HANDS, KeypointSet
from ..integration.smoothing import smooth_whole_body
from ..files.mesh_export import write_glb, write_obj
from ..geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from .detection import Detection
from .frankmocap_pkl import write_frankmocap_pickles
from .progress import RunProgress
from .records import PARAM_FIELDS, FrameRecord, read_frame_record, record_path
from .tracking import link_tracks

__all__ = ["DEFAULT_FPS", "OutputOptions", "RunFacts", "RunOutputs", "finalize_run", "image_vertices", "in_batches",
           "people_image_vertices", "read_track"]

DEFAULT_FPS = 30.0
"""Frame rate assumed for image folders (BVH frame time, rendered video)."""
_BATCH = 16
"""Frames of a track per `in_batches` call: every track, whatever its length, runs one program per
function (a photo's track of 1 frame is padded to 16: a few milliseconds, against a second program)."""


def _records(out: Path) -> list[FrameRecord]:
    records, index = [], 0
    while (record := read_frame_record(record_path(out, index))) is not None:
        records.append(record)
        index += 1
    return records


def _detections(record: FrameRecord, keypoint_set: KeypointSet) -> list[Detection]:
    a = record.arrays
    return [Detection(a["keypoints"][p].astype(np.float64), keypoint_set, a["body_box"][p],
                      tuple(None if np.isnan(b).any() else b for b in a["hand_boxes"][p]))
            for p in range(record.num_people)]


def image_vertices(model: SmplxModel, params: SmplxParams, camera, scale, top_left):
    """Vertices (V, 3) of one person in the image frame: x right, y down, pixels; z depth in pixels
    (larger = farther), from its SMPL-X parameters, body camera `[s, tx, ty]` and crop
    (`camera.body_camera_to_image`)."""
    return body_camera_to_image(smplx_forward(model, params).vertices, camera, CropInfo(scale, top_left))


def _model_vertices(model: SmplxModel, params: SmplxParams, camera, scale, top_left):
    """Vertices (V, 3) of one person in the model frame, metres (camera and crop unused)."""
    return smplx_forward(model, params).vertices


def _image_joints(model: SmplxModel, params: SmplxParams, camera, scale, top_left):
    """The 127 joints (127, 3) of one person in image pixels (+ depth)."""
    return body_camera_to_image(smplx_joints(model, params), camera, CropInfo(scale, top_left))


_PER_FRAME = {fn: jax.jit(jax.vmap(fn, in_axes=(None, 0, 0, 0, 0)))
              for fn in (image_vertices, _model_vertices, _image_joints)}


def people_image_vertices(model: SmplxModel, arrays: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Each person's (V, 3) image-frame vertices (pixels + depth) from one frame record's arrays,
    the people padded to a power of two so that few programs are compiled (`fmocap live`)."""
    people = len(arrays["camera"])
    if not people:
        return []
    _, out = next(in_batches(image_vertices, model, arrays, batch=1 << (people - 1).bit_length()))
    return list(out)


def in_batches(fn, model, arrays: dict[str, np.ndarray], rows: np.ndarray | None = None, batch: int = _BATCH):
    """`fn` over the rows `rows` (default: all) of a track's or a frame's arrays (a record's or a
    track's fields: the SMPL-X parameters, `camera`, `crop_scale`, `crop_top_left`), jitted and
    vmapped over fixed batches of `batch` rows (the last padded with its last row, so one program
    serves every track); yields `(rows of the batch, fn's output for them)`.

    `fn`: `image_vertices` (the output (n, V, 3)), or this module's `_model_vertices` or `_image_joints`."""
    rows = np.arange(len(arrays["camera"])) if rows is None else np.asarray(rows)
    for s in range(0, len(rows), batch):
        chunk = rows[s:s + batch]
        idx = np.concatenate([chunk, np.full(batch - len(chunk), chunk[-1])])
        # numpy rows copied with `device_put` (`jnp.asarray` would build one copy program per shape)
        params = SmplxParams(*(jax.device_put(arrays[f][idx]) for f in PARAM_FIELDS))
        out = _PER_FRAME[fn](model, params, jax.device_put(arrays["camera"][idx]),
                             jax.device_put(np.asarray(arrays["crop_scale"][idx], np.float32)),
                             jax.device_put(np.asarray(arrays["crop_top_left"][idx], np.float32)))
        yield chunk, np.asarray(out)[: len(chunk)]


def _smoothed(track: dict[str, np.ndarray], frames: np.ndarray) -> dict[str, np.ndarray]:
    """The track's parameters and camera smoothed over time with the paper's kernel; gaps get zero
    weight. The cameras are smoothed in image coordinates (all expressed in the track's first crop,
    then each put back into its frame's crop), so a body box that jitters does not move the root. Rotations are smoothed on SO(3) (`smooth_rotations`): the paper's per-component filter
    fails at angle pi, where a person facing the camera's global orientation lives (a half turn
    about x), since rotation vectors there flip sign from frame to frame."""
    first, count = int(frames[0]), int(frames[-1] - frames[0] + 1)
    rows = frames - first
    crops = CropInfo(jnp.asarray(track["crop_scale"], jnp.float32), jnp.asarray(track["crop_top_left"], jnp.float32))
    reference = jax.tree.map(lambda a: a[0], crops)
    # The cameras in one crop (the track's first), i.e. in image coordinates: each frame's own crop
    # follows its detection's box, which jitters; smoothing [s, tx, ty] relative to it would carry
    # that jitter into the root.
    to_reference = jax.vmap(body_camera_for_crop, in_axes=(0, 0, None))
    common = dict(track, camera=np.asarray(to_reference(jnp.asarray(track["camera"], jnp.float32), crops, reference)))
    dense = {}
    for name in (*PARAM_FIELDS, "camera"):
        values = np.repeat(common[name][:1], count, axis=0)
        values[rows] = common[name]
        dense[name] = values
    weights = np.zeros(count, np.float32)
    weights[rows] = 1.0
    clip = WholeBody(params=SmplxParams(*(jnp.asarray(dense[f]) for f in PARAM_FIELDS)),
                     camera=jnp.asarray(dense["camera"]), hands_used=jnp.zeros((count, 2), bool))
    smooth = smooth_whole_body(clip, frame_weights=jnp.asarray(weights), rotation_aware=True)
    out = dict(track)
    for name in PARAM_FIELDS:
        out[name] = np.asarray(getattr(smooth.params, name))[rows].astype(track[name].dtype)
    back = jax.vmap(body_camera_for_crop, in_axes=(0, None, 0))(jnp.asarray(smooth.camera)[rows], reference, crops)
    out["camera"] = np.asarray(back).astype(track["camera"].dtype)
    return out


def _upright_params(track: dict[str, np.ndarray]) -> SmplxParams:
    """The track's parameters with the global orientation turned from the image frame (y down) to
    the model frame (y up), for BVH."""
    rot = jax.vmap(lambda aa: UPRIGHT @ axis_angle_to_matrix(aa))(jnp.asarray(track["global_orient"]))
    fields = {f: track[f] for f in PARAM_FIELDS}
    fields["global_orient"] = np.asarray(jax.vmap(matrix_to_axis_angle)(rot), np.float32)
    return SmplxParams(**fields)


def _root_translation(track: dict[str, np.ndarray], joints_image: np.ndarray) -> np.ndarray:
    """(T, 3) metres: the pelvis's image motion relative to the first frame, over the first frame's
    pixels per metre (`(S / 2) s`, S the crop side), y up, no depth."""
    pelvis = joints_image[:, 0, :2]
    side = 224.0 / track["crop_scale"][0]
    pixels_per_metre = 0.5 * side * float(track["camera"][0, 0])
    move = (pelvis - pelvis[:1]) / max(pixels_per_metre, 1e-6)
    return np.stack([move[:, 0], -move[:, 1], np.zeros(len(move))], axis=1)


def read_track(path) -> dict[str, np.ndarray]:
    """A `tracks/track_*.npz` as a dict of arrays."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


@dataclasses.dataclass(frozen=True)
class OutputOptions:
    """Which outputs a run writes besides each track's motion (`run.RunOptions.output_options`)."""

    exports: tuple[str, ...] = ()
    """A subset of `obj`, `glb`, `bvh`, `pkl` (the module docstring)."""
    smooth: bool = False
    """Smooth each track over time (`_smoothed`)."""
    render: str | None = None
    """None, `mp4` or `png`."""
    side_view: bool = True
    """With `render`: a side view beside each frame."""
    render_keypoints: bool = False
    """With `render`: each person's detected keypoints and fitted joints drawn over the frame too."""
    extra_joint_regressor: Path | None = None
    """FrankMocap's `J_regressor_extra_smplx.npy` for the pkl's 49 joints; None: our approximation
    (`body.spin_joints.default_extra_regressor`)."""


@dataclasses.dataclass(frozen=True)
class RunFacts:
    """How a run was made: what `summary.json` says of it besides its frames and tracks, and where
    its input is (rendered from again; the pickles name its images)."""

    input_path: Path | str
    """The input (an image, a folder of images or a video); `fmocap live`: the camera or stream."""
    mode: str
    """The integration that ran: `copy-paste` or `optimize`."""
    detector: str
    """`openpose`, `mediapipe` or `none`."""
    keypoint_set: KeypointSet | None
    """The records' keypoints; None: there are none (people then join tracks in area order)."""
    fps: float | None = None
    """The source's frame rate (the BVH's frame time, the rendered video's rate); None: `DEFAULT_FPS`."""
    modules: dict[str, str] = dataclasses.field(default_factory=dict)
    """What predicted the bodies and the hands (`run.module_sources`)."""
    source: dict = dataclasses.field(default_factory=dict)
    """What the input held (`kind`, for a video the frames expected and decoded)."""
    detector_counts: dict[str, int] = dataclasses.field(default_factory=dict)
    """What the detector left out (MediaPipe's `people_rejected` and `hands_dropped`); {} if nothing
    is counted."""
    notes: tuple[str, ...] = ()
    """What the user was told about the run, one line each."""
    write_times: dict[int, float] = dataclasses.field(default_factory=dict)
    """Each frame's record-writing seconds by frame index (the summary's `timings_s["write"]`, None
    for a frame missing here)."""

    @property
    def frame_rate(self) -> float:
        """`fps`, or `DEFAULT_FPS` where it is unknown (image folders)."""
        return self.fps or DEFAULT_FPS


class Track(NamedTuple):
    """One person over the frames of its track."""

    arrays: dict[str, np.ndarray]
    """The records' per-person fields (`records.FrameRecord.arrays`) with leading axis T, the track's
    frames in order; smoothed over time when asked."""
    joints_image: np.ndarray
    """(T, 127, 3) the SMPL-X joints in the image frame (pixels, z depth in pixels)."""


class RunTracks(NamedTuple):
    """A run's records and its people linked into tracks (`_write_tracks`)."""

    records: list[FrameRecord]
    """Every frame's record, in frame order."""
    of_person: dict[tuple[int, int], tuple[int, int]]
    """`(frame, person)` -> `(track id, row in the track)`."""
    tracks: dict[int, Track]
    """Track id -> the track, in increasing id order."""


class RunOutputs(NamedTuple):
    """What `finalize_run` made."""

    written: list[Path]
    seconds: dict[str, float]
    """Wall time of `export` (tracks, BVH, meshes, pickles, the summary) and, when asked, `render`."""
    problems: list[str]
    """Outputs that failed while the others were written, one line each (`render: ...`)."""


def finalize_run(out: Path, model: SmplxModel, facts: RunFacts, outputs: OutputOptions = OutputOptions(),
                 progress: RunProgress | None = None) -> RunOutputs:
    """Build every output of a run from its records (see the module docstring).

    Args:
      out: the run folder, its records (`frames/`) finished.
      model: the body model the records were fitted with.
      facts: how the run was made (the summary's entries, the input to render from).
      outputs: which outputs besides the motion.
      progress: reports the stages `export` (tracks), `meshes`, `pkl` and `render` (frames), and
        checks for Ctrl-C at each step; None: silent.
    Returns:
      The files, the stages' seconds and the failed outputs (a failed render is recorded, not raised;
      Ctrl-C is raised after the summary records an interrupted render).
    """
    progress = progress or RunProgress(enabled=False)
    started = time.perf_counter()
    tracks, tracks_summary, written = _write_tracks(out, model, _records(out), facts, outputs, progress)
    mesh_kinds = [k for k in ("obj", "glb") if k in outputs.exports]
    if mesh_kinds:
        written += _meshes(out, model, tracks, mesh_kinds, progress)
    if "pkl" in outputs.exports:
        written += _pickles(out, model, facts.input_path, tracks, outputs.extra_joint_regressor, progress)
    summary = _summary(tracks, tracks_summary, facts, outputs)
    atomic_write_json(out / "summary.json", summary)  # before the render: whatever it does, this stays
    written.append(out / "summary.json")
    seconds = {"export": time.perf_counter() - started}
    problems: list[str] = []
    if outputs.render:
        started = time.perf_counter()

        def record_render(entry: dict) -> None:
            summary["render"] = entry
            atomic_write_json(out / "summary.json", summary)

        entry, files = _render(out, model, tracks, facts, outputs, progress, record_render)
        written += files
        if entry["problem"] is not None:
            problems.append(f"render: {entry['problem']}")
        seconds["render"] = time.perf_counter() - started
    return RunOutputs(written, seconds, problems)


def _linked(records: list[FrameRecord], keypoint_set: KeypointSet | None) -> dict[int, list[tuple[int, int]]]:
    """Track id -> its `(frame, person)`s in frame order: people linked across frames by their
    keypoints (`tracking.link_tracks`); without keypoints, each frame's people in area order."""
    if keypoint_set is not None:
        track_ids = link_tracks([_detections(r, keypoint_set) for r in records],
                                image_sizes=[r.meta["image_size"] for r in records])
    else:
        track_ids = [list(range(r.num_people)) for r in records]
    members: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for f, ids in enumerate(track_ids):
        for p, t in enumerate(ids):
            members[t].append((f, p))
    return members


def _write_tracks(out: Path, model: SmplxModel, records: list[FrameRecord], facts: RunFacts, outputs: OutputOptions,
                  progress: RunProgress) -> tuple[RunTracks, list[dict], list[Path]]:
    """Per track, `tracks/track_{id:03d}.npz` (the motion, smoothed when asked) and with `bvh` its
    BVH. Returns the tracks, their `summary.json` entries and the files written."""
    members = _linked(records, facts.keypoint_set)
    keypoint_set_name = (facts.keypoint_set or OPENPOSE_BODY25_HANDS).name
    written: list[Path] = []
    (out / "tracks").mkdir(exist_ok=True)
    of_person: dict[tuple[int, int], tuple[int, int]] = {}
    tracks_summary, tracks = [], {}
    progress.begin("export", len(members), "tracks", first_step="first track",
                   detail=", ".join(["motion", *(k for k in ("bvh", "obj", "glb", "pkl") if k in outputs.exports)]))
    for n, t in enumerate(sorted(members)):
        rows = members[t]
        frames = np.array([f for f, _ in rows])
        arrays = {k: np.stack([records[f].arrays[k][p] for f, p in rows]) for k in records[0].arrays}
        if outputs.smooth and len(rows) > 1:
            arrays = _smoothed(arrays, frames)
        joints = np.concatenate([j for _, j in in_batches(_image_joints, model, arrays)])
        tracks[t] = Track(arrays, joints)
        for i, (f, p) in enumerate(rows):
            of_person[(f, p)] = (t, i)
        path = out / "tracks" / f"track_{t:03d}.npz"
        payload = {k: v for k, v in arrays.items() if k not in ("hand_boxes",)}
        payload.update(frame_index=np.array([records[f].meta["index"] for f in frames]),
                       frame_name=np.array([records[f].meta["name"] for f in frames]),
                       joints_image=joints[..., :2].astype(np.float32), smoothed=np.array(bool(outputs.smooth)),
                       keypoint_set=np.array(keypoint_set_name), fps=np.array(facts.frame_rate),
                       seen=arrays["keypoints"][..., 2] > 0)
        _write_npz(path, payload)
        files = {"motion": path.name}
        written.append(path)
        if "bvh" in outputs.exports:
            from ..body.bvh import write_bvh

            bvh = out / "tracks" / f"track_{t:03d}.bvh"
            write_bvh(bvh, model, _upright_params(arrays), facts.frame_rate, _root_translation(arrays, joints))
            files["bvh"] = bvh.name
            written.append(bvh)
        tracks_summary.append({"id": t, "first_frame": int(records[frames[0]].meta["index"]),
                               "last_frame": int(records[frames[-1]].meta["index"]), "num_frames": len(rows),
                               "files": files})
        progress.advance(n + 1)
    progress.end()
    return RunTracks(records, of_person, tracks), tracks_summary, written


def _write_npz(path: Path, payload: dict[str, np.ndarray]) -> None:
    """`np.savez` of `payload` to `path`, atomically."""
    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **payload)

    atomic_write(path, write)


def _summary(tracks: RunTracks, tracks_summary: list[dict], facts: RunFacts, outputs: OutputOptions) -> dict:
    """`summary.json`'s content (its `render` entry comes with the render)."""
    frames = []
    for f, record in enumerate(tracks.records):
        entry = {k: record.meta[k] for k in ("index", "name", "image_size", "problem", "people_skipped", "timings_s")}
        write_s = facts.write_times.get(record.meta["index"])
        entry["timings_s"] = {**entry["timings_s"], "write": None if write_s is None else round(write_s, 5)}
        entry["people"] = [dict(person, track_id=tracks.of_person[(f, p)][0])
                           for p, person in enumerate(record.meta["people"])]
        frames.append(entry)
    return {
        "input": str(facts.input_path), "source": facts.source, "mode": facts.mode, "detector": facts.detector,
        "modules": facts.modules, "detector_counts": facts.detector_counts,
        "keypoint_set": None if facts.keypoint_set is None else facts.keypoint_set.name,
        "smoothed": bool(outputs.smooth), "notes": list(facts.notes), "num_frames": len(tracks.records),
        "frames": frames, "tracks": tracks_summary,
    }


def _pickles(out: Path, model: SmplxModel, input_path, tracks: RunTracks, extra_joint_regressor: Path | None,
             progress: RunProgress) -> list[Path]:
    """`--export pkl`: FrankMocap's per-frame pickles (`frankmocap_pkl.write_frankmocap_pickles`)."""
    progress.begin("pkl", len(tracks.records), "frames")
    people = {fp: {k: v[i] for k, v in tracks.tracks[t].arrays.items()}  # each person's row of its track (views)
              for fp, (t, i) in tracks.of_person.items()}
    written = write_frankmocap_pickles(out, model, input_path, tracks.records, people, extra_joint_regressor,
                                       on_frame=progress.advance)
    progress.advance(len(tracks.records))
    progress.end()
    return written


def _meshes(out: Path, model: SmplxModel, tracks: RunTracks, mesh_kinds: list[str], progress: RunProgress) -> list[Path]:
    """`--export obj,glb`: one mesh per frame and person, computed a batch of frames at a time
    (memory stays bounded)."""
    faces = np.asarray(model.faces)
    written = []
    (out / "meshes").mkdir(exist_ok=True)
    frame_of = defaultdict(dict)  # track -> row -> frame
    for (f, _), (t, i) in tracks.of_person.items():
        frame_of[t][i] = f
    progress.begin("meshes", len(tracks.of_person), "meshes", first_step="first batch", detail=", ".join(mesh_kinds))
    done = 0
    for t, track in tracks.tracks.items():
        upright = {**track.arrays, **_upright_params(track.arrays)._asdict()}
        translation = _root_translation(track.arrays, track.joints_image)
        for rows, verts in in_batches(_model_vertices, model, upright):
            for i, v in zip(rows, verts):
                for kind in mesh_kinds:
                    path = out / "meshes" / f"{tracks.records[frame_of[t][i]].meta['name']}_track{t:03d}.{kind}"
                    (write_obj if kind == "obj" else write_glb)(path, v + translation[i], faces)
                    written.append(path)
            done += len(rows)
            progress.advance(done)
    progress.end()
    return written


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _render(out: Path, model: SmplxModel, tracks: RunTracks, facts: RunFacts, outputs: OutputOptions,
            progress: RunProgress, record_render: Callable[[dict], None]) -> tuple[dict, list[Path]]:
    """`--render`: the meshes over each frame and a side view (a second pass over the input), the
    people in it at the depths their scales give (`overlay.scene_vertices`).

    With `outputs.render_keypoints` (`--render-keypoints`), each person's detected keypoints and
    fitted joints (the track's image joints) are drawn over the frame too (`overlay.draw_keypoints`),
    in `facts.keypoint_set`'s terms; None: the known set with the records' number of keypoints.

    Each PNG has its frame's size; an MP4 has the first frame's, other sizes letterboxed into it
    (`overlay.FrameWriter`). A failure (anything but Ctrl-C) ends the render, not the run.
    `record_render(entry)` puts the summary's `render` entry on disk: called when the render ends,
    and on Ctrl-C (its `problem` then says so) before the interrupt goes on.

    Returns:
      The `render` entry (`kind`, `path`, `frames` written, for an MP4 its `size` [H, W] and the
      frames `letterboxed`, `problem`: why it failed, or None) and the files written.
    """
    from .overlay import FrameWriter, overlay_frame
    from .sources import open_source

    faces = np.asarray(model.faces)
    records = tracks.records
    kset = None
    if outputs.render_keypoints and records:
        from ..integration.keypoints import MEDIAPIPE_HOLISTIC

        count = records[0].arrays["keypoints"].shape[-2]
        kset = facts.keypoint_set or next((s for s in (OPENPOSE_BODY25_HANDS, MEDIAPIPE_HOLISTIC)
                                           if s.num_keypoints == count), None)
    target = out / ("render.mp4" if outputs.render == "mp4" else "render")
    entry = {"kind": outputs.render, "path": target.name, "frames": 0, "problem": None}
    drawable = sum(1 for r in records if r.meta["image_size"] is not None)
    writer = None

    def finish(problem: str | None) -> None:
        if writer is not None:
            entry["frames"] = writer.count
            if outputs.render == "mp4" and writer.frame_shape is not None:
                entry.update(size=list(writer.frame_shape[:2]), letterboxed=writer.letterboxed)
        entry["problem"] = problem

    try:  # from the start line on, a Ctrl-C is recorded in the summary
        progress.begin("render", drawable, "frames", first_step="first frame", detail=target.name)
        with FrameWriter(target, facts.frame_rate, outputs.render) as writer:
            for frame in open_source(facts.input_path).frames():
                if frame.index >= len(records):
                    break
                if frame.image is None:
                    continue
                meshes, points, scales = [], [], []
                for p in range(records[frame.index].num_people):
                    t, i = tracks.of_person[(frame.index, p)]
                    track = tracks.tracks[t]
                    (_, verts), = in_batches(image_vertices, model, track.arrays, [i], batch=1)
                    meshes.append((verts[0], faces))
                    scales.append(float(image_pixels_per_metre(track.arrays["camera"][i], CropInfo(
                        track.arrays["crop_scale"][i], track.arrays["crop_top_left"][i]))))
                    if kset is not None:
                        points.append((track.arrays["keypoints"][i], track.joints_image[i, :, :2]))
                writer.write(overlay_frame(frame.image, meshes, side_view=outputs.side_view,
                                           keypoints=points, keypoint_set=kset, pixels_per_metre=scales))
                progress.advance(writer.count)
    except KeyboardInterrupt:
        finish("interrupted (Ctrl-C)")
        record_render(entry)
        raise
    except Exception as err:  # an optional output: recorded, the run's other outputs stay
        finish(_one_line(err))
        progress.end(f"failed: {entry['problem']}")
    else:
        finish(None)
        progress.end(target.name)
    record_render(entry)
    written = [target] if entry["problem"] is None or outputs.render == "png" else []
    return entry, written
