"""`--export pkl`: FrankMocap's per-frame prediction pickle (`save_pred_to_pkl` of its demo).

`DIR/mocap/{frame}_prediction_result.pkl`, one per frame with people in it (FrankMocap writes none
for a frame without a body; a person whose body crop was rejected is left out, where FrankMocap lists
a None), holding what its `demo_frankmocap.py --save_pred_pkl` holds
(`mocap_utils/demo_utils.py`, `integration/copy_and_paste.py`; `docs/frankmocap-conventions.md` §4, §6),
with its types and shapes, so that its own reader (`demo/demo_visualize_prediction.py`) rebuilds the
meshes from it:

* an `OrderedDict`: `demo_type` "frank", `smpl_type` "smplx", `image_path` (absolute: the image; for
  a folder the frame's file; for a video, which FrankMocap's reader cannot open, the frame written as
  `mocap/{frame}.jpg`), `body_bbox_list` (per person `(x, y, w, h)` float32), `hand_bbox_list` (per
  person `{"left_hand", "right_hand"}`: `(x, y, w, h)` float32 or None), `save_mesh` False (so, as in
  its writer, no key naming "vertices"), `pred_output_list`;
* per person (`PERSON_KEYS`): the integrated body (`pred_body_pose` (1, 72) axis-angle: global
  orientation, 21 body joints, then SPIN's two palm rotations; `pred_betas` (1, 10); `pred_camera`
  (3,) `[s, tx, ty]` with `bbox_scale_ratio` (float) and `bbox_top_left` (2,) int64 of the body
  crop; `pred_{left,right}_hand_pose` (1, 45)), its joints in image pixels + depth
  (`pred_body_joints_img` (49, 3): SPIN's 49, `body.spin_joints`; `pred_{l,r}hand_joints_img`
  (21, 3) in OpenPose hand order), `faces`, and the networks' own outputs beside it:
  `*_hand_{local,global}_orient_body` (1, 3) the body network's wrist (local: relative to the
  elbow; global: on the body network's chain), `*_hand_global_orient_hand` (1, 3) the hand network's
  orientation, `*_hand_local_orient_hand` (1, 3) Γ of it, `pred_*_hand_betas` (1, 10),
  `*_hand_camera` (3,), `*_hand_bbox_scale_ratio` (float), `*_hand_bbox_top_left` (2,) int32.

Where a hand network did not run for a hand (a missing hand, no hand weights, the demo's simulated
modules), its `*_hand_{local,global}_orient_hand`, betas, camera and crop are None, as FrankMocap
writes for a missing hand. Where the body network did not run (no body weights, simulated modules), the
`*_hand_{local,global}_orient_body` are the integrated (fitted) body's wrists and `pred_body_pose`'s
palm rows are zero. The integrated body is the run's (copy-and-paste or the fit, smoothed with
`--smooth`); a fit therefore also fills `pred_body_pose`, `pred_betas`, `pred_camera` and the hand
poses where FrankMocap has the networks' copy-and-paste.

Arrays are pickled under NumPy 1's module names (`numpy.core.multiarray`), which NumPy 2 also
loads: FrankMocap's environment has NumPy 1, which cannot import NumPy 2's `numpy._core`.
"""

from __future__ import annotations

import os
import pickle
import pickletools
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from ..body import skeleton
from ..body.body_model import SmplxModel, SmplxParams, smplx_forward
from ..body.skeleton import HAND_ORDER
from ..body.spin_joints import default_extra_regressor, load_extra_regressor, spin_joints
from ..files.atomic_files import atomic_write_bytes
from ..geometry.camera import CropInfo, body_camera_to_image
from ..geometry.rotation import matrix_to_axis_angle
from ..integration.wrist import wrist_global_rotmats
from .records import PARAM_FIELDS, FrameRecord
from .sources import open_source

__all__ = ["FOLDER", "PERSON_KEYS", "write_frankmocap_pickles"]

FOLDER = "mocap"
"""FrankMocap's output folder for the pickles (`DIR/mocap/`)."""
PERSON_KEYS = (
    "faces", "bbox_scale_ratio", "bbox_top_left", "pred_camera", "pred_body_pose", "pred_betas",
    "pred_body_joints_img", "pred_lhand_joints_img", "pred_rhand_joints_img",
    "left_hand_local_orient_body", "left_hand_global_orient_body",
    "right_hand_local_orient_body", "right_hand_global_orient_body",
    "left_hand_local_orient_hand", "left_hand_global_orient_hand",
    "right_hand_local_orient_hand", "right_hand_global_orient_hand",
    "pred_left_hand_pose", "pred_right_hand_pose",
    "pred_left_hand_betas", "left_hand_camera", "left_hand_bbox_scale_ratio", "left_hand_bbox_top_left",
    "pred_right_hand_betas", "right_hand_camera", "right_hand_bbox_scale_ratio", "right_hand_bbox_top_left",
)
"""A person's keys, in FrankMocap's order (its `pred_vertices_smpl` / `pred_vertices_img` are left
out, as its writer does without `--save_mesh`)."""
_BATCH = 16
_HAND_JOINTS = np.array([skeleton.LEFT_HAND_OPENPOSE_JOINTS, skeleton.RIGHT_HAND_OPENPOSE_JOINTS])


def _person_geometry(model: SmplxModel, params: SmplxParams, camera, scale, top_left, extra_regressor):
    """One person's pkl geometry: SPIN's 49 joints (49, 3) and the two hands' OpenPose joints
    (2, 21, 3) in image pixels + depth (computed in the model frame, then imaged by the body camera,
    as FrankMocap does), and the wrists' global orientations (2, 3) axis-angle."""
    out = smplx_forward(model, params)
    crop = CropInfo(scale, top_left)
    body = body_camera_to_image(spin_joints(out.vertices, out.joints, extra_regressor), camera, crop)
    hands = body_camera_to_image(out.joints[_HAND_JOINTS.reshape(-1)], camera, crop).reshape(2, 21, 3)
    wrists = jax.vmap(matrix_to_axis_angle)(wrist_global_rotmats(params))
    return body, hands, wrists


_batched_geometry = jax.jit(jax.vmap(_person_geometry, in_axes=(None, 0, 0, 0, 0, None)))


def _geometry(model, people: list[Mapping[str, np.ndarray]], extra_regressor: np.ndarray):
    """`_person_geometry` of every person, in fixed batches of `_BATCH` (one program serves all)."""
    results = []
    for s in range(0, len(people), _BATCH):
        chunk = people[s:s + _BATCH]
        chunk = chunk + [chunk[-1]] * (_BATCH - len(chunk))
        stack = lambda key, dtype=jnp.float32: jnp.asarray(np.stack([p[key] for p in chunk]), dtype)  # noqa: E731
        params = SmplxParams(*(stack(f) for f in PARAM_FIELDS))
        out = _batched_geometry(model, params, stack("camera"), stack("crop_scale"), stack("crop_top_left"),
                                jnp.asarray(extra_regressor))
        out = [np.asarray(a, np.float32) for a in out]
        results += [tuple(a[i] for a in out) for i in range(min(_BATCH, len(people) - s))]
    return results


def _row(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, np.float32).reshape(1, -1)


def _frankmocap_person(person: Mapping[str, np.ndarray], body_joints, hand_joints, fit_wrists, faces) -> dict:
    """One person's `pred_output_list` entry (`PERSON_KEYS`) from its record fields (`records`:
    the integrated body and `ModuleOutputs`, NaN where a network did not run) and its geometry."""
    body_ran = bool(np.isfinite(person["body_wrist_local"]).all())
    palms = person["body_palms"] if body_ran else np.zeros((2, 3), np.float32)
    betas = np.zeros(10, np.float32)
    betas[: min(10, len(person["betas"]))] = person["betas"][:10]
    entry = {
        "faces": faces,
        "bbox_scale_ratio": float(person["crop_scale"]),
        "bbox_top_left": np.rint(person["crop_top_left"]).astype(np.int64),
        "pred_camera": np.asarray(person["camera"], np.float32),
        "pred_body_pose": _row(np.concatenate([person["global_orient"][None], person["body_pose"], palms])),
        "pred_betas": _row(betas),
        "pred_body_joints_img": body_joints,
        "pred_lhand_joints_img": hand_joints[0],
        "pred_rhand_joints_img": hand_joints[1],
    }
    for h, side in enumerate(HAND_ORDER):
        fitted_local = person["body_pose"][skeleton.WRIST_JOINTS[side] - 1]
        entry[f"{side}_hand_local_orient_body"] = _row(person["body_wrist_local"][h] if body_ran else fitted_local)
        entry[f"{side}_hand_global_orient_body"] = _row(person["body_wrist_global"][h] if body_ran else fit_wrists[h])
    hand_ran = [bool(np.isfinite(person["hand_camera"][h]).all()) for h in range(2)]
    for h, side in enumerate(HAND_ORDER):
        entry[f"{side}_hand_local_orient_hand"] = _row(person["hand_local_orient"][h]) if hand_ran[h] else None
        entry[f"{side}_hand_global_orient_hand"] = _row(person["hand_global_orient"][h]) if hand_ran[h] else None
    for side in HAND_ORDER:
        entry[f"pred_{side}_hand_pose"] = _row(person[f"{side}_hand_pose"])
    for h, side in enumerate(HAND_ORDER):
        ran = hand_ran[h]
        entry[f"pred_{side}_hand_betas"] = _row(person["hand_betas"][h]) if ran else None
        entry[f"{side}_hand_camera"] = np.asarray(person["hand_camera"][h], np.float32) if ran else None
        entry[f"{side}_hand_bbox_scale_ratio"] = float(person["hand_crop_scale"][h]) if ran else None
        entry[f"{side}_hand_bbox_top_left"] = (np.rint(person["hand_crop_top_left"][h]).astype(np.int32)
                                               if ran else None)
    return {key: entry[key] for key in PERSON_KEYS}


def _numpy1_loadable(data: bytes) -> bytes:
    """A protocol-3 pickle with NumPy 2's `numpy._core.multiarray` globals renamed to NumPy 1's
    `numpy.core.multiarray` (NumPy 2 keeps `_reconstruct` and `scalar` there for old pickles)."""
    pieces, last = [], 0
    for op, arg, pos in pickletools.genops(data):
        if op.name == "GLOBAL" and arg.startswith("numpy._core.multiarray "):
            module, name = arg.split(" ")
            pieces += [data[last:pos], f"cnumpy.core.multiarray\n{name}\n".encode()]
            last = pos + len(f"c{module}\n{name}\n")
    return b"".join([*pieces, data[last:]])


def _box(box: np.ndarray) -> np.ndarray | None:
    return None if np.isnan(box).any() else np.asarray(box, np.float32)


class _FrameImages:
    """Each frame's `image_path`: the image; in a folder the frame's file (a folder's frames are its
    non-hidden files sorted by name, `sources.FrameSource`); for a video the frame written as
    `DIR/mocap/{name}.jpg` (the video decoded again, in order)."""

    def __init__(self, input_path: Path, folder: Path):
        self.input_path, self.folder = Path(input_path).absolute(), folder
        source = open_source(input_path)
        self.kind = source.kind
        self._frames = source.frames() if self.kind == "video" else None
        self._files = (sorted(p for p in self.input_path.iterdir() if p.is_file() and not p.name.startswith("."))
                       if self.kind == "folder" else [])

    def path(self, record: FrameRecord) -> Path:
        index, name = record.meta["index"], record.meta["name"]
        if self.kind == "image":
            return self.input_path
        if self.kind == "folder":
            return self._files[index] if index < len(self._files) else self.input_path / name
        target = self.folder / f"{name}.jpg"
        for frame in self._frames:
            if frame.index == index:
                ok, encoded = cv2.imencode(".jpg", frame.image)
                if ok:
                    atomic_write_bytes(target, encoded.tobytes())
                break
        return target

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()  # releases the video


def write_frankmocap_pickles(
    out: Path,
    model: SmplxModel,
    input_path: Path,
    records: Sequence[FrameRecord],
    people: Mapping[tuple[int, int], Mapping[str, np.ndarray]],
    extra_joint_regressor: str | os.PathLike | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> list[Path]:
    """Write `DIR/mocap/{frame}_prediction_result.pkl` for every frame with people (module docstring).

    Args:
      out: the run folder.
      model: the body model.
      input_path: the run's input (image, folder or video).
      records: the frame records, in order.
      people: `(frame position, person)` -> that person's fields: a frame record's arrays at the
        person (the integrated body possibly replaced by its track's smoothed one).
      extra_joint_regressor: FrankMocap's `J_regressor_extra_smplx.npy` (9, V) for the 49 joints;
        None: `body.spin_joints.default_extra_regressor` (our approximation).
      on_frame: called with the number of frames done after each frame (progress).
    Returns:
      The files written (pickles, and a video's frame images).
    Raises:
      ModelFileError: a bad `extra_joint_regressor` (one line).
    """
    regressor = (default_extra_regressor(model) if extra_joint_regressor is None
                 else load_extra_regressor(extra_joint_regressor, model.num_vertices))
    folder = out / FOLDER
    folder.mkdir(exist_ok=True)
    faces = np.asarray(model.faces)
    images = _FrameImages(input_path, folder)
    written: list[Path] = []
    frames = [f for f, record in enumerate(records) if record.num_people]
    try:
        for start in range(0, len(frames), _BATCH):
            batch = frames[start:start + _BATCH]
            keys = [(f, p) for f in batch for p in range(records[f].num_people)]
            geometry = dict(zip(keys, _geometry(model, [people[k] for k in keys], regressor)))
            for f in batch:
                record, a = records[f], records[f].arrays
                image = images.path(record)
                written += [image] if images.kind == "video" else []
                payload = OrderedDict([
                    ("demo_type", "frank"), ("smpl_type", "smplx"), ("image_path", os.path.abspath(image)),
                    ("body_bbox_list", [np.asarray(box, np.float32) for box in a["body_box"]]),
                    ("hand_bbox_list", [{"left_hand": _box(boxes[0]), "right_hand": _box(boxes[1])}
                                        for boxes in a["hand_boxes"]]),
                    ("save_mesh", False),
                    ("pred_output_list", [_frankmocap_person(people[(f, p)], *geometry[(f, p)], faces)
                                          for p in range(record.num_people)]),
                ])
                path = folder / f"{record.meta['name']}_prediction_result.pkl"
                atomic_write_bytes(path, _numpy1_loadable(pickle.dumps(payload, protocol=3)))
                written.append(path)
                if on_frame is not None:
                    on_frame(f + 1)
    finally:
        images.close()
    return written
