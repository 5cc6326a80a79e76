"""SPIN's 49 body joints of an SMPL-X body, as FrankMocap's body module outputs them.

FrankMocap's SMPL-X wrapper (`bodymocap/models/smpl.py`, joint tables in `bodymocap/constants.py`)
gives, besides the mesh, 49 joints in SPIN's order (`pred_body_joints_img` of its saved pkl):

1. 45 joints taken from the 127 of `smplx`: SMPL-X joints 0-21 (pelvis to wrists), 28 and 43 (the
   left and right `middle1` knuckles, where SMPL has its hand joints 22 and 23) and 55-75 (the 21
   vertex joints: nose, eyes, ears, feet, fingertips) (`SMPLX_TO_SPIN45`);
2. 9 more joints regressed from the posed vertices by a (9, V) matrix (FrankMocap's
   `J_regressor_extra_smplx.npy`, 9 x 10475, a download of its own) (`EXTRA_JOINT_NAMES`);
3. the 45 + 9 indexed by SPIN's joint map into 49: the 25 OpenPose BODY_25 joints, then SPIN's 24
   "ground-truth" joints (LSP, MPII, H36M) (`SPIN_JOINT_NAMES`, `SPIN_JOINT_MAP`).

FrankMocap's extra regressor is not redistributable and absent here; `default_extra_regressor`
builds our own 9 rows from the model's own data (**an approximation**, see its docstring), and
`load_extra_regressor` reads FrankMocap's file (or any (9, V) matrix) when you have it.
Units and frames are the inputs': the joints are computed in the model frame, metres, as FrankMocap
does, before any camera.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..errors import ModelFileError
from . import skeleton
from .body_model import SmplxModel

__all__ = ["EXTRA_JOINT_NAMES", "SMPLX_TO_SPIN45", "SPIN_JOINT_MAP", "SPIN_JOINT_NAMES",
           "default_extra_regressor", "load_extra_regressor", "spin_joints"]

SMPLX_TO_SPIN45: tuple[int, ...] = (*range(22), 28, 43, *range(55, 76))
"""Indices into the 127 `smplx` joints of the 45 joints SPIN's layout takes from SMPL-X."""

EXTRA_JOINT_NAMES: tuple[str, ...] = (
    "Right Hip", "Left Hip", "Neck (LSP)", "Top of Head (LSP)", "Pelvis (MPII)", "Thorax (MPII)",
    "Spine (H36M)", "Jaw (H36M)", "Head (H36M)",
)
"""The 9 vertex-regressed joints (rows of the extra regressor; joints 45-53 of the 54)."""

SPIN_JOINT_NAMES: tuple[str, ...] = (
    "OP Nose", "OP Neck", "OP RShoulder", "OP RElbow", "OP RWrist", "OP LShoulder", "OP LElbow",
    "OP LWrist", "OP MidHip", "OP RHip", "OP RKnee", "OP RAnkle", "OP LHip", "OP LKnee", "OP LAnkle",
    "OP REye", "OP LEye", "OP REar", "OP LEar", "OP LBigToe", "OP LSmallToe", "OP LHeel",
    "OP RBigToe", "OP RSmallToe", "OP RHeel",
    "Right Ankle", "Right Knee", "Right Hip", "Left Hip", "Left Knee", "Left Ankle", "Right Wrist",
    "Right Elbow", "Right Shoulder", "Left Shoulder", "Left Elbow", "Left Wrist", "Neck (LSP)",
    "Top of Head (LSP)", "Pelvis (MPII)", "Thorax (MPII)", "Spine (H36M)", "Jaw (H36M)", "Head (H36M)",
    "Nose", "Left Eye", "Right Eye", "Left Ear", "Right Ear",
)
"""SPIN's 49 joint names, in order: 25 OpenPose BODY_25, then 24 ground-truth joints."""

SPIN_JOINT_MAP: tuple[int, ...] = (
    24, 12, 17, 19, 21, 16, 18, 20, 0, 2, 5, 8, 1, 4, 7, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34,
    8, 5, 45, 46, 4, 7, 21, 19, 17, 16, 18, 20, 47, 48, 49, 50, 51, 52, 53, 24, 26, 25, 28, 27,
)
"""For each of the 49 joints, its index among the 45 SMPL-X joints followed by the 9 extra ones."""

NUM_EXTRA_JOINTS = len(EXTRA_JOINT_NAMES)
TOP_OF_HEAD_VERTICES = 10
"""How many of the highest head vertices (rest pose) average into our top of the head."""


def spin_joints(
    vertices: Float[Array, "V 3"], joints: Float[Array, "127 3"], extra_regressor: Float[Array, "9 V"]
) -> Float[Array, "49 3"]:
    """SPIN's 49 joints of one posed SMPL-X body (see the module docstring).

    Args:
      vertices: (V, 3) posed vertices (`smplx_forward(...).vertices`), any frame and unit.
      joints: (127, 3) the same body's `smplx` joints, same frame and unit.
      extra_regressor: (9, V) the extra joints' vertex regressor (`default_extra_regressor`,
        `load_extra_regressor`).
    Returns:
      (49, 3) in `SPIN_JOINT_NAMES` order, in the inputs' frame and unit.
    """
    extra = jnp.matmul(extra_regressor.astype(vertices.dtype), vertices, precision="highest")
    joints54 = jnp.concatenate([joints[np.asarray(SMPLX_TO_SPIN45)], extra])
    return joints54[np.asarray(SPIN_JOINT_MAP)]


def default_extra_regressor(model: SmplxModel) -> np.ndarray:
    """Our own (9, V) extra-joint regressor for `model`, built from its `J_regressor` and vertices.

    **An approximation** of FrankMocap's `J_regressor_extra_smplx.npy`, which was fitted to the
    annotation conventions of LSP, MPII and Human3.6M; ours places each joint by the SMPL-X
    skeleton (`J` below: rows of the model's joint regressor, applied to the posed vertices), rows in
    `EXTRA_JOINT_NAMES` order:

    * Right Hip, Left Hip: `J[right_hip]`, `J[left_hip]`;
    * Neck (LSP): `J[neck]`;
    * Top of Head (LSP): the mean of the `TOP_OF_HEAD_VERTICES` highest vertices (rest pose, y up)
      of those skinned mostly to the head joint;
    * Pelvis (MPII): the mid-hip `(J[left_hip] + J[right_hip]) / 2`;
    * Thorax (MPII): between the shoulders, `(J[left_shoulder] + J[right_shoulder]) / 2`;
    * Spine (H36M): halfway between our MPII pelvis and thorax;
    * Jaw (H36M): `J[jaw]`;
    * Head (H36M): halfway between `J[head]` and our top of the head.

    Every row sums to 1 (as the model's joint regressor's do), so the joints move with the mesh
    under any similarity of it (a camera, a crop).

    Returns:
      (9, V) float32.
    """
    regressor = np.asarray(model.J_regressor, np.float64)
    weights = np.asarray(model.lbs_weights)
    rest = np.asarray(model.v_template)
    j = {name: regressor[skeleton.JOINT_NAMES.index(name)] for name in
         ("left_hip", "right_hip", "neck", "head", "left_shoulder", "right_shoulder", "jaw")}
    head = np.flatnonzero(weights.argmax(axis=1) == skeleton.JOINT_NAMES.index("head"))
    if head.size == 0:
        raise ModelFileError("the body model has no vertex skinned mostly to the head joint: cannot place the top "
                             "of the head (give --extra-joint-regressor)")
    top = np.zeros(model.num_vertices)
    top[head[np.argsort(rest[head, 1])[-TOP_OF_HEAD_VERTICES:]]] = 1.0
    top /= top.sum()
    pelvis = 0.5 * (j["left_hip"] + j["right_hip"])
    thorax = 0.5 * (j["left_shoulder"] + j["right_shoulder"])
    rows = [j["right_hip"], j["left_hip"], j["neck"], top, pelvis, thorax, 0.5 * (pelvis + thorax), j["jaw"],
            0.5 * (j["head"] + top)]
    return np.stack(rows).astype(np.float32)


def load_extra_regressor(path: str | os.PathLike, num_vertices: int) -> np.ndarray:
    """Read an extra-joint regressor (FrankMocap's `J_regressor_extra_smplx.npy`) for a model.

    Args:
      path: a `.npy` file holding a (9, V) real matrix (no pickles).
      num_vertices: the model's vertex count V.
    Returns:
      (9, V) float32.
    Raises:
      ModelFileError: (one line, naming the file) missing, unreadable, not a (9, V) real matrix,
        or holding non-finite values.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"extra joint regressor not found: {path}")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ModelFileError(f"{path}: not a readable .npy array ({reason})") from None
    if not isinstance(data, np.ndarray):
        data.close()
        raise ModelFileError(f"{path}: expected one .npy array, got an .npz archive")
    expected = (NUM_EXTRA_JOINTS, num_vertices)
    if data.shape != expected or data.dtype.kind not in "fiu":
        raise ModelFileError(f"{path}: expected a real {expected} extra joint regressor for this model "
                             f"({num_vertices} vertices), got {data.dtype} {data.shape}")
    if not np.isfinite(data).all():
        raise ModelFileError(f"{path}: the extra joint regressor holds non-finite values")
    return data.astype(np.float32)
