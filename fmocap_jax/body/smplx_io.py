"""Reading official SMPL-X model files (`.npz` / `.pkl`) into validated numpy arrays.

The layout is described in `docs/smplx-format.md`. `.npz` files are read with
`allow_pickle=False`, and only the keys below (official v1.1 files also hold object arrays such as
`joint2num`, which are never read). `.pkl` files go through `safe_pickle.safe_load_pickle`.

Shapes below: V vertices (10475), F faces (20908), S shape components (20 in v1.0 files, 400 in v1.1).
"""

from __future__ import annotations

import os
import tokenize
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from fmocap_jax.errors import ModelFileError
from fmocap_jax.files.safe_pickle import MALFORMED_PICKLE_ERRORS, PickledSparseMatrix, safe_load_pickle
from fmocap_jax.body.skeleton import NUM_JOINTS, NUM_LANDMARKS, NUM_POSE_BASIS, PARENTS

__all__ = [
    "EXPRESSION_SPACE_DIM",
    "MIN_SHAPE_COMPONENTS",
    "OPTIONAL_KEYS",
    "REQUIRED_KEYS",
    "SHAPE_SPACE_DIM",
    "read_smplx_file",
    "shape_space_layout",
    "split_shapedirs",
]

SHAPE_SPACE_DIM = 300
"""Shape components in a v1.1 file (`shapedirs[..., :300]`); smplx's `SMPL.SHAPE_SPACE_DIM`."""
EXPRESSION_SPACE_DIM = 100
"""Expression components in a v1.1 file (`shapedirs[..., 300:400]`); smplx's `SMPLX.EXPRESSION_SPACE_DIM`."""
MIN_SHAPE_COMPONENTS = 20
"""v1.0 files hold 10 shape + 10 expression components; fewer cannot be split."""
# smplx, for files with fewer than 300 / 400 components: betas capped at 10; expression read from 10:20
_V10_NUM_BETAS = _V10_NUM_EXPRESSION = 10

_NUM_HAND_POSE = 45  # 15 hand joints x 3
_ROOT_PARENTS = (-1, 2**32 - 1)  # kintree_table[0, 0] as int64: -1 (also uint64's -1), or uint32's -1
_NUM_CONTOUR_BINS, _NUM_CONTOUR_POINTS = 79, 17  # dynamic landmarks: yaw bins -39..39 degrees


class _Key(NamedTuple):
    """How one key is checked: its shape (ints, or 'V' / 'F' / 'S' fixed by the first key using them)."""

    shape: tuple[int | str, ...]
    integer: bool = False


_REQUIRED: dict[str, _Key] = {
    "v_template": _Key(("V", 3)),
    "f": _Key(("F", 3), integer=True),
    "shapedirs": _Key(("V", 3, "S")),
    "posedirs": _Key(("V", 3, NUM_POSE_BASIS)),
    "J_regressor": _Key((NUM_JOINTS, "V")),
    "weights": _Key(("V", NUM_JOINTS)),
    "kintree_table": _Key((2, NUM_JOINTS), integer=True),
    "hands_componentsl": _Key((_NUM_HAND_POSE, _NUM_HAND_POSE)),
    "hands_componentsr": _Key((_NUM_HAND_POSE, _NUM_HAND_POSE)),
    "hands_meanl": _Key((_NUM_HAND_POSE,)),
    "hands_meanr": _Key((_NUM_HAND_POSE,)),
    "lmk_faces_idx": _Key((NUM_LANDMARKS,), integer=True),
    "lmk_bary_coords": _Key((NUM_LANDMARKS, 3)),
}
_OPTIONAL: dict[str, _Key] = {
    "dynamic_lmk_faces_idx": _Key((_NUM_CONTOUR_BINS, _NUM_CONTOUR_POINTS), integer=True),
    "dynamic_lmk_bary_coords": _Key((_NUM_CONTOUR_BINS, _NUM_CONTOUR_POINTS, 3)),
}
_FACE_INDEX_KEYS = ("lmk_faces_idx", "dynamic_lmk_faces_idx")

REQUIRED_KEYS: tuple[str, ...] = tuple(_REQUIRED)
OPTIONAL_KEYS: tuple[str, ...] = tuple(_OPTIONAL)
"""Only both or neither: the face-contour landmarks that smplx uses with `use_face_contour=True`."""


def read_smplx_file(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Reads and checks an SMPL-X model file.

    Args:
        path: an official `SMPLX_*.npz` or `SMPLX_*.pkl` file (or one in the same layout).

    Returns:
        The keys `REQUIRED_KEYS` and those of `OPTIONAL_KEYS` that the file has:
        `v_template (V, 3)`, `f (F, 3)`, `shapedirs (V, 3, S)`, `posedirs (V, 3, 486)`,
        `J_regressor (55, V)` (dense, also when the file holds a sparse matrix), `weights (V, 55)`,
        `kintree_table (2, 55)` with `kintree_table[0]` equal to `skeleton.PARENTS` (root -1),
        `hands_components{l,r} (45, 45)`, `hands_mean{l,r} (45,)`, `lmk_faces_idx (51,)`,
        `lmk_bary_coords (51, 3)`, and optionally `dynamic_lmk_faces_idx (79, 17)`,
        `dynamic_lmk_bary_coords (79, 17, 3)`. Floats are float64, indices int64; all are finite and
        the face and vertex indices in range. `shape_space_layout(out['shapedirs'])` tells v1.0 from v1.1.

    Raises:
        ModelFileError: the file is missing, not a readable .npz / .pkl, or lacks a key or has one of the
            wrong shape, dtype or values. The message is one line naming the file (and the key).
        UnsafePickleError: a .pkl names a global that a model file never holds.
    """
    path = Path(path)
    values = {key: _checked_dtype(path, key, value) for key, value in _read_raw(path).items()}
    _check_shapes(path, values)
    arrays = {key: _typed(path, key, value) for key, value in values.items()}
    _check_values(path, arrays)
    arrays["kintree_table"] = _checked_kintree(path, arrays["kintree_table"])
    return arrays


def shape_space_layout(shapedirs: np.ndarray) -> Literal["v1.0", "v1.1"]:
    """The file version that the shape space's size implies, as smplx tells them apart.

    Args:
        shapedirs: `(V, 3, S)`.

    Returns:
        `'v1.1'` when S >= 400 (300 shape + 100 expression components), else `'v1.0'` (10 + 10 in S = 20).
    """
    return "v1.1" if shapedirs.shape[-1] >= SHAPE_SPACE_DIM + EXPRESSION_SPACE_DIM else "v1.0"


def split_shapedirs(
    shapedirs: np.ndarray, num_betas: int, num_expression: int
) -> tuple[np.ndarray, np.ndarray]:
    """Splits the shape space into shape and expression directions exactly as smplx 0.1.28 does.

    smplx's rules (`SMPL.__init__` and `SMPLX.__init__`), for S = `shapedirs.shape[-1]`:

    - betas: `shapedirs[..., :n]`, with n capped at 10 when S < 300, else at 300.
    - expression: when S < 400 (v1.0), columns from 10, n capped at 10; otherwise columns from 300,
      n capped at 100.

    A request above a cap is capped, as smplx does, with a `UserWarning` (smplx prints a notice for every
    small file instead). Two smplx quirks are kept or noted: a file with 300 <= S < 400 columns gets up to
    300 betas *and* expression from columns 10:20, which overlap (no official file has such S); and for
    S < 400 smplx always slices all ten columns 10:20 even when fewer expression components are asked for,
    which breaks its own forward pass, so here the slice is `10:10 + n`.

    Args:
        shapedirs: `(V, 3, S)` with S >= 20.
        num_betas: shape components asked for (smplx's default is 10).
        num_expression: expression components asked for (smplx's default is 10).

    Returns:
        `betas_dirs (V, 3, nb)` and `expr_dirs (V, 3, ne)`, views of `shapedirs`, with `nb`, `ne` the
        counts after the caps.

    Raises:
        ValueError: a negative count, or `shapedirs` not of shape `(V, 3, S >= 20)`.
    """
    if num_betas < 0 or num_expression < 0:
        raise ValueError(f"num_betas={num_betas} and num_expression={num_expression} must be >= 0")
    if shapedirs.ndim != 3 or shapedirs.shape[1] != 3 or shapedirs.shape[-1] < MIN_SHAPE_COMPONENTS:
        raise ValueError(f"shapedirs has shape {shapedirs.shape}, expected (V, 3, S) with S >= 20")
    num_columns = shapedirs.shape[-1]
    betas_cap = _V10_NUM_BETAS if num_columns < SHAPE_SPACE_DIM else SHAPE_SPACE_DIM
    if shape_space_layout(shapedirs) == "v1.0":
        expr_start, expr_cap = _V10_NUM_BETAS, _V10_NUM_EXPRESSION
    else:
        expr_start, expr_cap = SHAPE_SPACE_DIM, EXPRESSION_SPACE_DIM
    num_betas = _capped(num_betas, betas_cap, "num_betas", num_columns)
    num_expression = _capped(num_expression, expr_cap, "num_expression", num_columns)
    return shapedirs[:, :, :num_betas], shapedirs[:, :, expr_start:expr_start + num_expression]


def _capped(count: int, cap: int, name: str, num_columns: int) -> int:
    if count > cap:
        warnings.warn(
            f"the model's shape space has {num_columns} components, of which smplx uses at most {cap} "
            f"for {name}: {name}={count} is capped at {cap}", UserWarning, stacklevel=3)
    return min(count, cap)


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------


def _read_raw(path: Path) -> dict[str, object]:
    """The wanted keys' raw values (arrays, or a sparse matrix for J_regressor) from a .npz or .pkl."""
    if not path.exists():
        raise ModelFileError(f"{path}: no such file")
    if path.is_dir():
        raise ModelFileError(f"{path}: is a directory, expected an SMPL-X .npz or .pkl file")
    readers = {".npz": _read_npz, ".pkl": _read_pkl}
    reader = readers.get(path.suffix.lower())
    if reader is None:
        raise ModelFileError(f"{path}: unsupported file type {path.suffix!r}, expected .npz or .pkl")
    return reader(path)


def _wanted_keys(path: Path, present: set[str]) -> list[str]:
    """REQUIRED_KEYS and the OPTIONAL_KEYS present; a missing key is an error."""
    for key in REQUIRED_KEYS:
        if key not in present:
            raise ModelFileError(
                f"{path}: missing key {key!r}; an SMPL-X model file has {', '.join(REQUIRED_KEYS)}")
    optional = [key for key in OPTIONAL_KEYS if key in present]
    if optional and len(optional) != len(OPTIONAL_KEYS):
        missing = next(key for key in OPTIONAL_KEYS if key not in present)
        raise ModelFileError(f"{path}: missing key {missing!r}; the face-contour landmarks need both "
                             f"{' and '.join(OPTIONAL_KEYS)}")
    return [*REQUIRED_KEYS, *optional]


_NPZ_ERRORS = (  # what damaged archives raise (found by fuzzing): zipfile, zlib, numpy's header parser
    zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError, MemoryError,
    RuntimeError,  # zipfile: encrypted member; NotImplementedError: unknown version or compression
    tokenize.TokenError,
)


def _read_npz(path: Path) -> dict[str, object]:
    try:
        archive = np.load(path, allow_pickle=False)
    except _NPZ_ERRORS as err:
        raise ModelFileError(f"{path}: not a readable .npz archive: {_one_line(err)}") from err
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ModelFileError(f"{path}: not an .npz archive, it holds a single .npy array")
    with archive:
        return _read_npz_keys(path, archive)


def _read_npz_keys(path: Path, archive: np.lib.npyio.NpzFile) -> dict[str, object]:
    """Reads only the wanted keys, so object arrays (`joint2num`, ...) are never touched."""
    out = {}
    for key in _wanted_keys(path, set(archive.files)):
        try:
            out[key] = archive[key]
        except _NPZ_ERRORS as err:
            raise ModelFileError(f"{path}: cannot read key {key!r}: {_one_line(err)}") from err
    return out


def _read_pkl(path: Path) -> dict[str, object]:
    try:
        data = safe_load_pickle(path)
    except (*MALFORMED_PICKLE_ERRORS, OSError) as err:
        raise ModelFileError(f"{path}: not a readable pickle: {_one_line(err)}") from err
    if not isinstance(data, dict):
        raise ModelFileError(f"{path}: holds a {type(data).__name__}, expected a dict of SMPL-X arrays")
    return {key: data[key] for key in _wanted_keys(path, set(data))}


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


# --------------------------------------------------------------------------------------------------
# Checking
# --------------------------------------------------------------------------------------------------


def _spec(key: str) -> _Key:
    return _REQUIRED.get(key) or _OPTIONAL[key]


def _checked_dtype(path: Path, key: str, value: object) -> np.ndarray | PickledSparseMatrix:
    """The value as an array of integers (index keys) or real numbers; J_regressor may stay sparse."""
    if isinstance(value, PickledSparseMatrix):
        if key != "J_regressor":
            raise ModelFileError(f"{path}: key {key!r} holds a sparse matrix, expected a dense array")
        return value
    try:
        array = np.asarray(value)
    except ValueError as err:
        raise ModelFileError(f"{path}: key {key!r} is not an array: {_one_line(err)}") from err
    kinds, wanted = ("iu", "integers") if _spec(key).integer else ("biuf", "real numbers")
    if array.dtype.kind not in kinds:
        raise ModelFileError(f"{path}: key {key!r} has dtype {array.dtype}, expected {wanted}")
    return array


def _typed(path: Path, key: str, value: np.ndarray | PickledSparseMatrix) -> np.ndarray:
    """Index keys as int64, real keys as float64; a sparse J_regressor (its shape checked) densified."""
    if isinstance(value, PickledSparseMatrix):
        try:
            value = value.toarray()
        except ValueError as err:
            raise ModelFileError(f"{path}: key {key!r} is a broken sparse matrix: {_one_line(err)}") from err
    return value.astype(np.int64 if _spec(key).integer else np.float64, copy=False)


def _show(shape: tuple[int | str, ...]) -> str:
    return f"({', '.join(map(str, shape))}{',' if len(shape) == 1 else ''})"


def _check_shapes(path: Path, values: dict[str, np.ndarray | PickledSparseMatrix]) -> None:
    """Each key's shape against its template; V, F, S are fixed by the first key that has them."""
    sizes: dict[str, int] = {}
    for key, value in values.items():
        template = _spec(key).shape
        shape = tuple(value.shape)
        expected = tuple(sizes.get(d, d) if isinstance(d, str) else d for d in template)
        if len(shape) != len(template) or any(isinstance(e, int) and e != n for e, n in zip(expected, shape)):
            raise ModelFileError(f"{path}: key {key!r} has shape {shape}, expected {_show(expected)}"
                                 f"{_named_sizes(template, sizes)}")
        sizes.update((d, n) for d, n in zip(template, shape) if isinstance(d, str))
    if sizes["S"] < MIN_SHAPE_COMPONENTS:
        raise ModelFileError(f"{path}: key 'shapedirs' has shape {values['shapedirs'].shape}, expected "
                             f"at least {MIN_SHAPE_COMPONENTS} components in its last axis")
    if sizes["V"] == 0 or sizes["F"] == 0:
        raise ModelFileError(f"{path}: the model has {sizes['V']} vertices and {sizes['F']} faces")


def _named_sizes(template: tuple[int | str, ...], sizes: dict[str, int]) -> str:
    """E.g. ' (V = 10475 from v_template)' for the sizes in `template` that earlier keys fixed."""
    sources = {"V": "v_template", "F": "f", "S": "shapedirs"}
    named = [f"{d} = {sizes[d]} from {sources[d]}" for d in dict.fromkeys(template) if d in sizes]
    return f" ({', '.join(named)})" if named else ""


def _check_values(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Real values finite; face corners in [0, V); landmark faces in [0, F)."""
    for key, array in arrays.items():
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            count = np.count_nonzero(~np.isfinite(array))
            raise ModelFileError(f"{path}: key {key!r} has {count} non-finite values (NaN or inf)")
    _check_range(path, "f", arrays["f"], len(arrays["v_template"]), "vertex")
    for key in _FACE_INDEX_KEYS:
        if key in arrays:
            _check_range(path, key, arrays[key], len(arrays["f"]), "face")


def _check_range(path: Path, key: str, indices: np.ndarray, size: int, what: str) -> None:
    low, high = int(indices.min()), int(indices.max())
    if low < 0 or high >= size:
        bad = low if low < 0 else high
        raise ModelFileError(f"{path}: key {key!r} holds {what} index {bad}, outside [0, {size})")


def _checked_kintree(path: Path, kintree: np.ndarray) -> np.ndarray:
    """`kintree_table` as int64 with the root's parent -1; its parents must be the SMPL-X tree.

    Like smplx, only row 0 (the parents) is used; whatever the root's entry holds becomes -1, but only the
    spellings of -1 (-1, and 2**32 - 1 as official files store it) are accepted.
    """
    root = int(kintree[0, 0])
    if root not in _ROOT_PARENTS:
        raise ModelFileError(f"{path}: key 'kintree_table' gives the root joint parent {root}, expected -1")
    out = kintree.copy()
    out[0, 0] = -1
    for joint, (parent, expected) in enumerate(zip(out[0].tolist(), PARENTS)):
        if parent != expected:
            raise ModelFileError(f"{path}: key 'kintree_table' is not the SMPL-X tree: joint {joint} has "
                                 f"parent {parent}, expected {expected}")
    return out
