"""Shared test helpers: random SMPL-X model files in the official layout, file-format utilities, and
the pipeline tests' shared clip, run options and one-line-error check.

`random_smplx_arrays` makes random-valued arrays of the official shapes (see
`docs/smplx-format.md`); `write_smplx` writes them as `.npz` or `.pkl` the way the official
files are written; `write_random_smplx` does both. The values are random but realistic in structure
(a 1.7 m point cloud, valid faces, sparse skinning weights whose rows sum to 1, ...), so the reference
`smplx` package loads these files like the real ones.
"""

from __future__ import annotations

import os
import pickle
import struct
from typing import Literal

import numpy as np
import scipy.sparse

from fmocap_jax.body.skeleton import JOINT_NAMES, NUM_JOINTS, NUM_LANDMARKS, NUM_POSE_BASIS, PARENTS

FULL_NUM_VERTS = 10475
FULL_NUM_FACES = 20908
UINT32_ROOT = 2**32 - 1
"""How official files store the root's parent (-1) in `kintree_table`."""

_JOINTS_PER_REGRESSOR_ROW = 20  # nonzeros per joint in the sparse J_regressor
_MAX_JOINTS_PER_VERTEX = 4  # skinning weights: 1-4 joints per vertex
_NUM_CONTOUR_BINS, _NUM_CONTOUR_POINTS = 79, 17


def random_smplx_arrays(
    *,
    seed: int = 0,
    num_verts: int = FULL_NUM_VERTS,
    num_faces: int = FULL_NUM_FACES,
    num_shape: int = 400,
    root_parent: int = -1,
) -> dict[str, np.ndarray]:
    """Random arrays with the keys, shapes and dtypes of an SMPL-X model file.

    Args:
        seed: for `np.random.default_rng`.
        num_verts, num_faces: V and F (official: 10475, 20908).
        num_shape: S, the last axis of `shapedirs` (v1.0: 20, v1.1: 400).
        root_parent: `kintree_table[0, 0]`; -1, or `UINT32_ROOT` as official files store it.

    Returns:
        `v_template (V, 3)`, `f (F, 3)` int32, `shapedirs (V, 3, S)`, `posedirs (V, 3, 486)`,
        `J_regressor (55, V)` (dense; ~20 nonzeros per row, rows sum to 1), `weights (V, 55)`
        (1-4 nonzeros per row, rows sum to 1), `kintree_table (2, 55)` int64, `hands_components{l,r}
        (45, 45)` orthonormal, `hands_mean{l,r} (45,)`, `lmk_faces_idx (51,)`, `lmk_bary_coords (51, 3)`,
        `dynamic_lmk_faces_idx (79, 17)`, `dynamic_lmk_bary_coords (79, 17, 3)`; floats are float64.
    """
    rng = np.random.default_rng(seed)
    box = np.array([0.8, 1.7, 0.3])
    return {
        "v_template": (rng.random((num_verts, 3)) - [0.5, 0.65, 0.5]) * box,
        "f": _random_faces(rng, num_verts, num_faces),
        "shapedirs": 0.01 * rng.standard_normal((num_verts, 3, num_shape)),
        "posedirs": 0.01 * rng.standard_normal((num_verts, 3, NUM_POSE_BASIS)),
        "J_regressor": _random_regressor(rng, num_verts),
        "weights": _random_weights(rng, num_verts),
        "kintree_table": np.array([[root_parent, *PARENTS[1:]], list(range(NUM_JOINTS))], dtype=np.int64),
        "hands_componentsl": _random_orthonormal(rng, 45),
        "hands_componentsr": _random_orthonormal(rng, 45),
        "hands_meanl": 0.1 * rng.standard_normal(45),
        "hands_meanr": 0.1 * rng.standard_normal(45),
        "lmk_faces_idx": rng.integers(num_faces, size=NUM_LANDMARKS).astype(np.int64),
        "lmk_bary_coords": rng.dirichlet(np.ones(3), size=NUM_LANDMARKS),
        "dynamic_lmk_faces_idx": rng.integers(num_faces, size=(_NUM_CONTOUR_BINS, _NUM_CONTOUR_POINTS)),
        "dynamic_lmk_bary_coords": rng.dirichlet(np.ones(3), size=(_NUM_CONTOUR_BINS, _NUM_CONTOUR_POINTS)),
    }


def write_smplx(
    path: str | os.PathLike[str],
    arrays: dict[str, np.ndarray],
    *,
    fmt: Literal["npz", "pkl"] = "npz",
    sparse_regressor: bool = False,
    py2_style: bool = False,
    protocol: int = 2,
    compressed: bool = False,
) -> None:
    """Writes model arrays the way the official files are written.

    Args:
        path: the file to write (its suffix is not changed).
        arrays: key -> array; written as given, so a test can drop, reshape or spoil keys.
        fmt: `'npz'` adds a 0-d object array `joint2num` (a dict) as official v1.1 .npz files hold, which a
            reader must never unpickle; `'pkl'` pickles a dict, with the strings `bs_style` / `bs_type` that
            SMPL-family .pkl files carry.
        sparse_regressor: .pkl only: store `J_regressor` as a `scipy.sparse.csc_matrix`, as official .pkl do.
        py2_style: .pkl only: write protocol 2 as Python 2's cPickle did (8-bit strings for str and bytes,
            `numpy.core.multiarray` and `scipy.sparse.csc` module names), to be read with encoding='latin1'.
        protocol: .pkl only, when not `py2_style`: the pickle protocol.
        compressed: .npz only: `np.savez_compressed`.
    """
    if fmt == "npz":
        save = np.savez_compressed if compressed else np.savez
        joint2num = np.array({name: i for i, name in enumerate(JOINT_NAMES)}, dtype=object)
        with open(path, "wb") as file:
            save(file, **arrays, joint2num=joint2num)
        return
    data: dict[str, object] = {**arrays, "bs_style": "lbs", "bs_type": "lrotmin"}
    if sparse_regressor:
        data["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    with open(path, "wb") as file:
        if py2_style:
            Py2StylePickler(file, protocol=2).dump(data)
        else:
            pickle.dump(data, file, protocol=protocol)


def write_random_smplx(
    path: str | os.PathLike[str],
    *,
    seed: int = 0,
    num_verts: int = FULL_NUM_VERTS,
    num_faces: int = FULL_NUM_FACES,
    num_shape: int = 400,
    fmt: Literal["npz", "pkl"] = "npz",
    sparse_regressor: bool = False,
    py2_style: bool = False,
    root_parent: int = -1,
) -> dict[str, np.ndarray]:
    """Writes a random SMPL-X model file of the full official shapes (by default); see `random_smplx_arrays`
    and `write_smplx` for the arguments.

    Returns:
        The arrays written (with `J_regressor` dense even when stored sparse).
    """
    arrays = random_smplx_arrays(seed=seed, num_verts=num_verts, num_faces=num_faces, num_shape=num_shape,
                                 root_parent=root_parent)
    write_smplx(path, arrays, fmt=fmt, sparse_regressor=sparse_regressor, py2_style=py2_style)
    return arrays


class Py2StylePickler(pickle._Pickler):
    """Writes pickles that look like Python 2 + numpy 1.x + old scipy ones.

    Python 2 had no bytes/str split: its 8-bit `str` went out as (SHORT_)BINSTRING, and numpy and scipy
    lived in `numpy.core.multiarray` and `scipy.sparse.csc`. Python 3 loads such a pickle only with
    `encoding='latin1'` (or 'bytes'), which turns the 8-bit strings (array data included) back into str.
    """

    dispatch = pickle._Pickler.dispatch.copy()
    MODULES = {"numpy._core.multiarray": "numpy.core.multiarray", "scipy.sparse._csc": "scipy.sparse.csc"}

    def save_8bit_string(self, obj: str | bytes) -> None:
        data = obj.encode("latin1") if isinstance(obj, str) else obj
        if len(data) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(data)]) + data)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(data)) + data)
        self.memoize(obj)

    dispatch[str] = save_8bit_string
    dispatch[bytes] = save_8bit_string

    def save_global(self, obj: object, name: str | None = None) -> None:
        name = name or obj.__qualname__
        module = pickle.whichmodule(obj, name)
        module = self.MODULES.get(module, module)
        self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode("ascii"))
        self.memoize(obj)


def _random_faces(rng: np.random.Generator, num_verts: int, num_faces: int) -> np.ndarray:
    """`(F, 3)` int32 triangles of three distinct vertices."""
    first = rng.integers(num_verts, size=num_faces)
    step1 = rng.integers(1, num_verts, size=num_faces)
    step2 = rng.integers(1, num_verts - 1, size=num_faces)
    step2 += step2 >= step1  # distinct from step1, and from 0
    corners = [first, (first + step1) % num_verts, (first + step2) % num_verts]
    return np.stack(corners, axis=1).astype(np.int32)


def _random_regressor(rng: np.random.Generator, num_verts: int) -> np.ndarray:
    """`(55, V)`: each joint a convex combination of ~20 random vertices."""
    regressor = np.zeros((NUM_JOINTS, num_verts))
    for joint in range(NUM_JOINTS):
        verts = rng.choice(num_verts, size=min(_JOINTS_PER_REGRESSOR_ROW, num_verts), replace=False)
        regressor[joint, verts] = rng.dirichlet(np.ones(len(verts)))
    return regressor


def _random_weights(rng: np.random.Generator, num_verts: int) -> np.ndarray:
    """`(V, 55)` skinning weights: 1-4 distinct joints per vertex, rows summing to 1."""
    joints = np.argsort(rng.random((num_verts, NUM_JOINTS)), axis=1)[:, :_MAX_JOINTS_PER_VERTEX]
    counts = rng.integers(1, _MAX_JOINTS_PER_VERTEX + 1, size=(num_verts, 1))
    values = rng.random((num_verts, _MAX_JOINTS_PER_VERTEX)) * (np.arange(_MAX_JOINTS_PER_VERTEX) < counts)
    values[:, 0] += 1e-3  # never an all-zero row
    weights = np.zeros((num_verts, NUM_JOINTS))
    np.put_along_axis(weights, joints, values, axis=1)
    return weights / weights.sum(axis=1, keepdims=True)


def _random_orthonormal(rng: np.random.Generator, size: int) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((size, size)))
    return q


# --------------------------------------------------------------------------------------------------
# The pipeline tests (the shared clip and runs are fixtures in conftest.py)
# --------------------------------------------------------------------------------------------------

DEMO_CLIP_FRAMES = 8
DEMO_CLIP_SIZE = (240, 320)
"""The shared demo clip's length and (H, W) in pixels: the pipeline tests that need no other clip use
it, so the programs that depend on its shapes (a chunk's fit, the render) compile once per process."""

UNTRAINED_RUN_OUTPUTS = {"exports": ("bvh", "pkl", "obj"), "render": "png"}
"""The outputs of conftest's `untrained_run` (besides `pipeline_options`)."""


def pipeline_options(clip, **fields):
    """`RunOptions` of a test run on `clip` (a `DemoClip`): its OpenPose keypoints, `--mode optimize`,
    chunks of 2, no progress lines; `fields` override or add options."""
    from fmocap_jax.pipeline.run import RunOptions

    return RunOptions(**{"mode": "optimize", "keypoints": clip.keypoints_dir, "chunk": 2, "progress": False, **fields})


def one_line_error(capsys, argv: list[str], *needles: str) -> str:
    """Runs `fmocap ARGV` in-process and checks that it exits 2 with one `fmocap: error:` line, no
    traceback, holding every needle; returns that line."""
    from fmocap_jax.cli import main

    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("fmocap: error:")]
    assert code == 2 and len(errors) == 1, err
    assert "Traceback" not in "\n".join(err)
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]
