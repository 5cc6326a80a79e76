"""Tests of `fmocap_jax.body.smplx_io` (reading SMPL-X files) and `fmocap_jax.files.safe_pickle` (restricted unpickling).

The random model files of `helpers.write_random_smplx` are also loaded by the reference `smplx` package, which
checks that the fixture writer is faithful to the official format and that `split_shapedirs` follows smplx.
"""

from __future__ import annotations

import collections
import io
import os
import pickle
import shlex
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import smplx
import torch
from helpers import (
    UINT32_ROOT,
    Py2StylePickler,
    random_smplx_arrays,
    write_random_smplx,
    write_smplx,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmocap_jax.errors import FmocapError, ModelFileError, UnsafePickleError
from fmocap_jax.files.safe_pickle import (
    DEFAULT_ALLOWED,
    CscMatrix,
    PickledArray,
    PickledSparseMatrix,
    SafeUnpickler,
    safe_load_pickle,
)
from fmocap_jax.body.skeleton import PARENTS
from fmocap_jax.body.smplx_io import (
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    read_smplx_file,
    shape_space_layout,
    split_shapedirs,
)

# ------------------------------------------------------------------------------------------------
# Fixtures
# ------------------------------------------------------------------------------------------------

# name: (fmt, num_shape, sparse_regressor, py2_style, root_parent), all of the full official size
FULL_FILES = {
    "npz-v1.1": ("npz", 400, False, False, -1),
    "npz-v1.0": ("npz", 20, False, False, UINT32_ROOT),
    "pkl-v1.1-sparse": ("pkl", 400, True, False, -1),
    "pkl-v1.0-dense": ("pkl", 20, False, False, -1),
    "pkl-v1.0-sparse-py2": ("pkl", 20, True, True, UINT32_ROOT),
}
TINY = dict(num_verts=30, num_faces=40, num_shape=20)  # for the error cases: small, still valid


@pytest.fixture(scope="module", params=list(FULL_FILES))
def full_file(request, tmp_path_factory) -> tuple[Path, dict[str, np.ndarray], str]:
    """(path, arrays written, fmt) of a full-size random model file."""
    fmt, num_shape, sparse, py2, root = FULL_FILES[request.param]
    path = tmp_path_factory.mktemp("models") / f"SMPLX_NEUTRAL.{fmt}"
    arrays = write_random_smplx(path, fmt=fmt, num_shape=num_shape, sparse_regressor=sparse, py2_style=py2,
                                root_parent=root)
    return path, arrays, fmt


@pytest.fixture(scope="module")
def npz_v11(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("v11") / "SMPLX_NEUTRAL.npz"
    write_random_smplx(path, seed=1)
    return path


@pytest.fixture(scope="module")
def npz_v10(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("v10") / "SMPLX_NEUTRAL.npz"
    write_random_smplx(path, seed=2, num_shape=20)
    return path


def _reference_smplx(path: Path, **kwargs) -> smplx.SMPLX:
    with warnings.catch_warnings():  # numpy.core / scipy.sparse.csc in py2-style files are deprecated names
        warnings.simplefilter("ignore", DeprecationWarning)
        return smplx.SMPLX(model_path=str(path), ext=path.suffix[1:], use_pca=False, num_pca_comps=45,
                           **kwargs)


def _expected(arrays: dict[str, np.ndarray], key: str) -> np.ndarray:
    """What the reader returns for a written key: the root's parent normalised to -1."""
    if key != "kintree_table":
        return arrays[key]
    kintree = arrays[key].copy()
    kintree[0, 0] = -1
    return kintree


def _error_message(excinfo: pytest.ExceptionInfo, path: Path) -> str:
    message = str(excinfo.value)
    assert "\n" not in message and str(path) in message, message
    return message


# ------------------------------------------------------------------------------------------------
# Faithful loading: ours and smplx's
# ------------------------------------------------------------------------------------------------


def test_loads_the_arrays_written(full_file):
    path, arrays, _ = full_file
    out = read_smplx_file(path)
    assert set(out) == set(REQUIRED_KEYS) | set(OPTIONAL_KEYS)
    for key in out:
        np.testing.assert_array_equal(out[key], _expected(arrays, key), err_msg=key)
        assert out[key].dtype == (np.int64 if arrays[key].dtype.kind in "iu" else np.float64), key
    assert out["kintree_table"][0].tolist() == list(PARENTS)
    layout = "v1.1" if arrays["shapedirs"].shape[-1] == 400 else "v1.0"
    assert shape_space_layout(out["shapedirs"]) == layout


def test_smplx_loads_the_same_file(full_file):
    """smplx reads our fixture as a real model; its buffers are ours (smplx rounds most through float32)."""
    path, _, _ = full_file
    ours = read_smplx_file(path)
    model = _reference_smplx(path, use_face_contour=True, flat_hand_mean=False)
    betas_dirs, expr_dirs = split_shapedirs(ours["shapedirs"], 10, 10)
    as_float32 = {
        "v_template": ours["v_template"],
        "shapedirs": betas_dirs,
        "expr_dirs": expr_dirs,
        "posedirs": ours["posedirs"].reshape(-1, 486).T,
        "J_regressor": ours["J_regressor"],
        "lbs_weights": ours["weights"],
        "lmk_bary_coords": ours["lmk_bary_coords"],
        "dynamic_lmk_bary_coords": ours["dynamic_lmk_bary_coords"],
        "left_hand_mean": ours["hands_meanl"],
        "right_hand_mean": ours["hands_meanr"],
    }
    for name, value in as_float32.items():
        np.testing.assert_array_equal(getattr(model, name).numpy(), value.astype(np.float32), err_msg=name)
    for name, key in [("faces_tensor", "f"), ("lmk_faces_idx", "lmk_faces_idx"),
                      ("dynamic_lmk_faces_idx", "dynamic_lmk_faces_idx")]:
        np.testing.assert_array_equal(getattr(model, name).numpy(), ours[key], err_msg=name)
    np.testing.assert_array_equal(model.parents.numpy(), ours["kintree_table"][0])
    np.testing.assert_array_equal(model.np_left_hand_components, ours["hands_componentsl"])
    np.testing.assert_array_equal(model.np_right_hand_components, ours["hands_componentsr"])
    output = model(return_verts=True)
    assert output.vertices.shape == (1, 10475, 3) and torch.isfinite(output.joints).all()


@pytest.mark.parametrize("num_betas, num_expression", [(10, 10), (300, 100), (16, 50), (0, 0)])
def test_split_shapedirs_matches_smplx_v11(npz_v11, num_betas, num_expression):
    shapedirs = read_smplx_file(npz_v11)["shapedirs"]
    model = _reference_smplx(npz_v11, num_betas=num_betas, num_expression_coeffs=num_expression)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no cap applies
        betas_dirs, expr_dirs = split_shapedirs(shapedirs, num_betas, num_expression)
    np.testing.assert_array_equal(model.shapedirs.numpy(), betas_dirs.astype(np.float32))
    np.testing.assert_array_equal(model.expr_dirs.numpy(), expr_dirs.astype(np.float32))
    assert (model.num_betas, model.num_expression_coeffs) == (num_betas, num_expression)


@pytest.mark.parametrize("path_fixture, num_betas, num_expression, capped", [
    ("npz_v11", 350, 10, (300, 10)),
    ("npz_v11", 10, 150, (10, 100)),
    ("npz_v10", 16, 10, (10, 10)),
    ("npz_v10", 10, 12, (10, 10)),
])
def test_split_shapedirs_caps_like_smplx(request, path_fixture, num_betas, num_expression, capped):
    path = request.getfixturevalue(path_fixture)
    shapedirs = read_smplx_file(path)["shapedirs"]
    model = _reference_smplx(path, num_betas=num_betas, num_expression_coeffs=num_expression)
    with pytest.warns(UserWarning, match="capped"):
        betas_dirs, expr_dirs = split_shapedirs(shapedirs, num_betas, num_expression)
    assert (betas_dirs.shape[-1], expr_dirs.shape[-1]) == capped
    assert (model.num_betas, model.num_expression_coeffs) == capped
    np.testing.assert_array_equal(model.shapedirs.numpy(), betas_dirs.astype(np.float32))
    np.testing.assert_array_equal(model.expr_dirs.numpy(), expr_dirs.astype(np.float32))


def test_split_shapedirs_v10_columns():
    """v1.0: betas from column 0, expression from column 10 (smplx would slice all of 10:20 for n < 10)."""
    shapedirs = np.arange(2 * 3 * 20, dtype=float).reshape(2, 3, 20)
    betas_dirs, expr_dirs = split_shapedirs(shapedirs, 7, 4)
    np.testing.assert_array_equal(betas_dirs, shapedirs[:, :, :7])
    np.testing.assert_array_equal(expr_dirs, shapedirs[:, :, 10:14])
    assert shape_space_layout(shapedirs) == "v1.0"


@pytest.mark.parametrize("shape, counts", [
    ((2, 3, 12), (10, 10)), ((2, 60), (10, 10)), ((2, 3, 20), (-1, 0)),
])
def test_split_shapedirs_rejects_bad_arguments(shape, counts):
    with pytest.raises(ValueError):
        split_shapedirs(np.zeros(shape), *counts)


def test_without_face_contour_keys(tmp_path):
    arrays = random_smplx_arrays(**TINY)
    for key in OPTIONAL_KEYS:
        del arrays[key]
    path = tmp_path / "model.npz"
    write_smplx(path, arrays)
    assert set(read_smplx_file(path)) == set(REQUIRED_KEYS)


# ------------------------------------------------------------------------------------------------
# Hostile pickles
# ------------------------------------------------------------------------------------------------


class _Reduce:
    """Pickles as the call `fn(*args)`: how a hostile file runs code on load."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def _touch(marker: Path) -> str:
    return f"touch {shlex.quote(str(marker))}"


def _nested_np_load(marker: Path) -> bytes:
    inner = marker.with_suffix(".inner.pkl")
    inner.write_bytes(pickle.dumps(_Reduce(os.system, _touch(marker))))
    return pickle.dumps(_Reduce(np.load, str(inner), None, True), protocol=2)


def _eval_open(marker: Path) -> str:
    return f"open({str(marker)!r}, 'w').close()"


def _getattr_chain(builtins: str):
    """`getattr(__import__('os'), 'system')(command)`, spelled by hand in protocol 0."""
    b = builtins.encode()
    return lambda m: (b"c" + b + b"\ngetattr\n(c" + b + b"\n__import__\n(Vos\ntRVsystem\ntR(V"
                      + _touch(m).encode() + b"\ntR.")


HOSTILE = [  # (the global refused, a builder of a pickle that creates `marker` when unpickled)
    pytest.param("os.system", lambda m: b"cos\nsystem\n(V" + _touch(m).encode() + b"\ntR.", id="GLOBAL"),
    pytest.param("posix.system", lambda m: pickle.dumps(_Reduce(os.system, _touch(m)), protocol=2),
                 id="posix"),
    pytest.param("posix.system", lambda m: b"(V" + _touch(m).encode() + b"\niposix\nsystem\n.", id="INST"),
    pytest.param("builtins.eval", lambda m: pickle.dumps(_Reduce(eval, _eval_open(m)), protocol=4),
                 id="STACK_GLOBAL-eval"),
    pytest.param("__builtin__.eval", lambda m: pickle.dumps(_Reduce(eval, _eval_open(m)), protocol=2),
                 id="py2-eval"),
    pytest.param("subprocess.Popen",
                 lambda m: pickle.dumps(_Reduce(subprocess.Popen, ["touch", str(m)]), protocol=5),
                 id="Popen"),
    pytest.param("builtins.getattr", _getattr_chain("builtins"), id="getattr"),
    pytest.param("__builtin__.getattr", _getattr_chain("__builtin__"), id="py2-getattr"),
    pytest.param("numpy.load", _nested_np_load, id="np.load"),
]


def _run_plain(data: bytes) -> None:
    """Unpickles without restriction, as `pickle.load` (and so smplx) would."""
    result = pickle.loads(data, encoding="latin1")
    if isinstance(result, subprocess.Popen):
        result.wait()


@pytest.mark.parametrize("name, build", HOSTILE)
def test_hostile_global_is_refused_before_it_runs(tmp_path, name, build):
    marker = tmp_path / "pwned"
    data = build(marker)
    _run_plain(data)
    assert marker.exists(), "the payload must be live, or the test proves nothing"
    marker.unlink()

    path = tmp_path / "hostile.pkl"
    path.write_bytes(data)
    with pytest.raises(UnsafePickleError) as excinfo:
        safe_load_pickle(path)
    message = _error_message(excinfo, path)
    assert f"refused to unpickle: it names the global '{name}', which a model file never holds" in message
    assert not marker.exists()


@pytest.mark.parametrize("fmt_options", [dict(protocol=2), dict(py2_style=True), dict(protocol=5)])
def test_hostile_value_inside_a_model_file(tmp_path, fmt_options):
    """The payload sits after genuine arrays; reading stops at it, and it never runs."""
    marker = tmp_path / "pwned"
    arrays = random_smplx_arrays(**TINY)
    arrays["lmk_bary_coords"] = _Reduce(os.system, _touch(marker))
    path = tmp_path / "model.pkl"
    write_smplx(path, arrays, fmt="pkl", **fmt_options)
    with pytest.raises(UnsafePickleError) as excinfo:
        read_smplx_file(path)
    assert "'posix.system'" in _error_message(excinfo, path)
    assert not marker.exists()


def test_object_array_is_refused_before_its_items_unpickle(tmp_path):
    marker = tmp_path / "pwned"
    payload = np.array([_Reduce(os.system, _touch(marker))], dtype=object)
    path = tmp_path / "object.pkl"
    path.write_bytes(pickle.dumps({"v_template": payload}, protocol=2))
    _run_plain(path.read_bytes())
    assert marker.exists(), "the payload must be live, or the test proves nothing"
    marker.unlink()
    with pytest.raises(UnsafePickleError, match="dtype object"):
        safe_load_pickle(path)
    assert not marker.exists()


@pytest.mark.parametrize("data, reason", [
    (b"\x80\x02cnumpy\nndarray\n(K\x03\x85U\x01Otq\x00R.", "calls numpy.ndarray"),
    (b"\x80\x02ccopy_reg\n_reconstructor\ncbuiltins\nobject\ncbuiltins\nobject\nN\x87R.", "_reconstructor"),
    (b"\x80\x02ccopyreg\n_reconstructor\ncscipy.sparse._csc\ncsc_matrix\nc__builtin__\nobject\n"
     b"K\x01\x87R.", "_reconstructor"),
    (b"\x80\x02c_codecs\nencode\nX\x01\x00\x00\x00aX\x05\x00\x00\x00utf-7\x86R.", "_codecs.encode"),
    (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nN}\x86b.", "modify the global"),
    (b"\x80\x02X\x01\x00\x00\x00aQ.", "persistent id"),
])
def test_admitted_globals_cannot_be_misused(data, reason):
    with pytest.raises(UnsafePickleError, match=reason):
        safe_load_pickle(io.BytesIO(data))


def test_build_cannot_modify_an_admitted_class():
    data = b"\x80\x02cscipy.sparse._csc\ncsc_matrix\nN}X\x07\x00\x00\x00toarrayK\x01s\x86b."
    with pytest.raises(TypeError):
        safe_load_pickle(io.BytesIO(data))
    assert callable(CscMatrix.toarray)


class _PersistentRef:
    """Stands for data kept outside the pickle, as torch.save keeps tensor storages."""

    def __init__(self, pid: str):
        self.pid = pid


def _pickle_with_persistent_id(obj: object) -> bytes:
    class Pickler(pickle.Pickler):
        def persistent_id(self, value):
            return value.pid if isinstance(value, _PersistentRef) else None

    buffer = io.BytesIO()
    Pickler(buffer, protocol=2).dump(obj)
    return buffer.getvalue()


def test_allow_list_and_persistent_hook_can_be_extended():
    data = _pickle_with_persistent_id({"state": collections.OrderedDict(a=1), "tensor": _PersistentRef("s0")})
    with pytest.raises(UnsafePickleError, match="collections.OrderedDict"):
        safe_load_pickle(io.BytesIO(data))
    allowed = {**DEFAULT_ALLOWED, ("collections", "OrderedDict"): collections.OrderedDict}
    with pytest.raises(UnsafePickleError, match="persistent id"):
        safe_load_pickle(io.BytesIO(data), allowed=allowed)
    out = safe_load_pickle(io.BytesIO(data), allowed=allowed, persistent_load=lambda pid: f"loaded {pid}")
    assert out == {"state": collections.OrderedDict(a=1), "tensor": "loaded s0"}


def test_subclass_extends_the_allow_list():
    class CheckpointUnpickler(SafeUnpickler):
        ALLOWED = {**DEFAULT_ALLOWED, ("collections", "OrderedDict"): collections.OrderedDict}
        FILE_KIND = "a checkpoint"

    data = pickle.dumps([collections.OrderedDict(a=np.arange(2.0))], protocol=2)
    (out,) = CheckpointUnpickler(io.BytesIO(data)).load()
    np.testing.assert_array_equal(out["a"], [0.0, 1.0])
    with pytest.raises(UnsafePickleError, match="which a checkpoint never holds"):
        CheckpointUnpickler(io.BytesIO(pickle.dumps(os.system))).load()


# ------------------------------------------------------------------------------------------------
# What the restricted unpickler admits
# ------------------------------------------------------------------------------------------------

ADMITTED = {
    "f8": np.arange(6.0).reshape(2, 3),
    "fortran_u4": np.asfortranarray(np.arange(6, dtype=np.uint32).reshape(2, 3)),
    "bool": np.array([True, False]),
    "str": np.array(["ab", "c"]),
    "bytes": np.array([b"xy"]),
    "empty": np.zeros((0, 3)),
    "big_endian": np.arange(3, dtype=">i4"),
    "complex": np.array([1 + 2j]),
    "strided_view": np.arange(10.0)[::2],
    "scalar_f4": np.float32(2.5),
    "scalar_i8": np.int64(7),
    "csc": scipy.sparse.csc_matrix(np.array([[0, 1.0], [2, 0]])),
    "csr": scipy.sparse.csr_matrix(np.array([[0, 3.0], [0, 4]])),
    "coo": scipy.sparse.coo_matrix(np.array([[5.0, 0], [0, 6]])),
    "csc_array": scipy.sparse.csc_array(np.eye(2)),
    "plain": ["lbs", 1, (2.0, None), {"k": b"v"}],
}


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5, "py2"])
def test_admitted_contents_load_like_plain_pickle(protocol):
    buffer = io.BytesIO()
    if protocol == "py2":  # scipy had no sparse arrays in Python 2's day
        Py2StylePickler(buffer, protocol=2).dump({k: v for k, v in ADMITTED.items() if k != "csc_array"})
    else:
        pickle.dump(ADMITTED, buffer, protocol=protocol)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        reference = pickle.loads(buffer.getvalue(), encoding="latin1")
    out = safe_load_pickle(io.BytesIO(buffer.getvalue()))
    assert out.keys() == reference.keys()
    for key, expected in reference.items():
        got = out[key]
        if scipy.sparse.issparse(expected):
            assert isinstance(got, PickledSparseMatrix), key
            expected, got = expected.toarray(), got.toarray()
        elif isinstance(expected, np.ndarray):
            assert type(got) is PickledArray, key
        if isinstance(expected, (np.ndarray, np.generic)):
            assert type(np.asarray(got)) is np.ndarray and np.asarray(got).dtype == expected.dtype, key
            np.testing.assert_array_equal(got, expected, err_msg=key)
        else:
            assert got == expected, key


# ------------------------------------------------------------------------------------------------
# Bad files: one-line ModelFileError naming the file and key
# ------------------------------------------------------------------------------------------------


@pytest.fixture(params=["npz", "pkl"])
def fmt(request) -> str:
    return request.param


def _write_tiny(tmp_path: Path, fmt: str, **changes) -> Path:
    """A tiny valid file with keys replaced (value) or removed (None)."""
    arrays = random_smplx_arrays(**TINY)
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    path = tmp_path / f"model.{fmt}"
    write_smplx(path, arrays, fmt=fmt)
    return path


def test_tiny_file_is_valid(tmp_path, fmt):
    assert read_smplx_file(_write_tiny(tmp_path, fmt))["v_template"].shape == (30, 3)


@pytest.mark.parametrize("key", [*REQUIRED_KEYS, "dynamic_lmk_bary_coords"])
def test_missing_key_names_it(tmp_path, fmt, key):
    path = _write_tiny(tmp_path, fmt, **{key: None})
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    assert f"missing key {key!r}" in _error_message(excinfo, path)


V, F = TINY["num_verts"], TINY["num_faces"]
WRONG_SHAPES = {
    "v_template": ((V, 2), "expected (V, 3)"),
    "f": ((F, 4), "expected (F, 3)"),
    "shapedirs": ((V, 3, 12), "at least 20"),
    "posedirs": ((V * 3, 486), f"expected ({V}, 3, 486)"),
    "J_regressor": ((54, V), f"expected (55, {V}) (V = {V} from v_template)"),
    "weights": ((V, 54), f"expected ({V}, 55)"),
    "kintree_table": ((2, 54), "expected (2, 55)"),
    "hands_componentsl": ((45,), "expected (45, 45)"),
    "hands_meanr": ((45, 1), "expected (45,)"),
    "lmk_faces_idx": ((50,), "expected (51,)"),
    "lmk_bary_coords": ((51, 2), "expected (51, 3)"),
    "dynamic_lmk_faces_idx": ((78, 17), "expected (79, 17)"),
}


@pytest.mark.parametrize("key", list(WRONG_SHAPES))
def test_wrong_shape_names_key_and_shapes(tmp_path, fmt, key):
    shape, expected = WRONG_SHAPES[key]
    dtype = np.int64 if key in ("f", "kintree_table", "lmk_faces_idx", "dynamic_lmk_faces_idx") else float
    path = _write_tiny(tmp_path, fmt, **{key: np.zeros(shape, dtype=dtype)})
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    message = _error_message(excinfo, path)
    assert f"key {key!r} has shape {shape}" in message and expected in message, message


def test_wrong_shape_of_sparse_regressor(tmp_path):
    arrays = random_smplx_arrays(**TINY)
    arrays["J_regressor"] = arrays["J_regressor"][:, :-1]
    path = tmp_path / "model.pkl"
    write_smplx(path, arrays, fmt="pkl", sparse_regressor=True)
    with pytest.raises(ModelFileError, match=r"'J_regressor' has shape \(55, 29\), expected \(55, 30\)"):
        read_smplx_file(path)


@pytest.mark.parametrize("key, value", [
    ("v_template", np.nan), ("posedirs", np.inf), ("hands_meanl", -np.inf),
])
def test_non_finite_values_name_the_key(tmp_path, fmt, key, value):
    array = random_smplx_arrays(**TINY)[key]
    array.reshape(-1)[3] = value
    path = _write_tiny(tmp_path, fmt, **{key: array})
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    assert f"key {key!r} has 1 non-finite values" in _error_message(excinfo, path)


def test_non_finite_sparse_regressor(tmp_path):
    arrays = random_smplx_arrays(**TINY)
    arrays["J_regressor"][0, arrays["J_regressor"][0] > 0] = np.nan
    path = tmp_path / "model.pkl"
    write_smplx(path, arrays, fmt="pkl", sparse_regressor=True)
    with pytest.raises(ModelFileError, match="'J_regressor' has .* non-finite"):
        read_smplx_file(path)


@pytest.mark.parametrize("key, index, message", [
    ("f", V, f"vertex index {V}, outside [0, {V})"),
    ("f", -1, "vertex index -1"),
    ("lmk_faces_idx", F, f"face index {F}, outside [0, {F})"),
    ("dynamic_lmk_faces_idx", F + 5, f"face index {F + 5}"),
])
def test_index_out_of_range(tmp_path, fmt, key, index, message):
    array = random_smplx_arrays(**TINY)[key].astype(np.int64)
    array.reshape(-1)[0] = index
    path = _write_tiny(tmp_path, fmt, **{key: array})
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    assert f"key {key!r} holds {message}" in _error_message(excinfo, path)


@pytest.mark.parametrize("joint, parent, message", [
    (5, 3, "joint 5 has parent 3, expected 2"),
    (0, 0, "root joint parent 0"),
    (0, 2**31, "root joint parent 2147483648"),
])
def test_other_kinematic_tree_is_refused(tmp_path, fmt, joint, parent, message):
    kintree = random_smplx_arrays(**TINY)["kintree_table"]
    kintree[0, joint] = parent
    path = _write_tiny(tmp_path, fmt, kintree_table=kintree)
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    assert f"'kintree_table'" in _error_message(excinfo, path) and message in str(excinfo.value)


def test_uint32_kintree_is_accepted(tmp_path, fmt):
    kintree = random_smplx_arrays(**TINY)["kintree_table"].astype(np.uint32)
    kintree[0, 0] = UINT32_ROOT
    out = read_smplx_file(_write_tiny(tmp_path, fmt, kintree_table=kintree))
    assert out["kintree_table"].dtype == np.int64 and out["kintree_table"][0].tolist() == list(PARENTS)


@pytest.mark.parametrize("key, value, message", [
    ("f", np.zeros((F, 3)), "has dtype float64, expected integers"),
    ("v_template", np.full((V, 3), "x"), "has dtype <U1, expected real numbers"),
    ("weights", np.zeros((V, 55), dtype=complex), "has dtype complex128, expected real numbers"),
])
def test_wrong_dtype_names_the_key(tmp_path, fmt, key, value, message):
    path = _write_tiny(tmp_path, fmt, **{key: value})
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    assert f"key {key!r} {message}" in _error_message(excinfo, path)


def _truncated(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _spoiled_middle(path: Path) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("spoil", [_truncated, _spoiled_middle])
@pytest.mark.parametrize("compressed", [False, True])
def test_corrupt_npz(tmp_path, spoil, compressed):
    path = tmp_path / "model.npz"
    write_smplx(path, random_smplx_arrays(**TINY), compressed=compressed)
    spoil(path)
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)


@pytest.mark.parametrize("data", [
    b"", b"\x80\x02}q\x00(X\x01\x00\x00\x00a", b"not a pickle at all", b"\x80\x02.",
])
def test_corrupt_pkl(tmp_path, data):
    path = tmp_path / "model.pkl"
    path.write_bytes(data)
    with pytest.raises(ModelFileError, match="not a readable pickle") as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)


def test_truncated_pkl(tmp_path):
    path = _write_tiny(tmp_path, "pkl")
    _truncated(path)
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)


def test_pkl_of_a_list(tmp_path):
    path = tmp_path / "model.pkl"
    path.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    with pytest.raises(ModelFileError, match="holds a list, expected a dict"):
        read_smplx_file(path)


@pytest.mark.parametrize("value, message", [
    ("a string", "has dtype <U8, expected real numbers"),
    ({"a": 1}, "has dtype object, expected real numbers"),
    ([[1.0], [2.0, 3.0]], "is not an array"),
    (scipy.sparse.csc_matrix(np.eye(3)), "holds a sparse matrix, expected a dense array"),
])
def test_pkl_value_that_is_not_an_array(tmp_path, value, message):
    path = _write_tiny(tmp_path, "pkl", v_template=value)
    with pytest.raises(ModelFileError, match=f"key 'v_template' {message}") as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)


def test_npz_that_is_an_npy(tmp_path):
    path = tmp_path / "model.npz"
    with open(path, "wb") as file:
        np.save(file, np.zeros(3))
    with pytest.raises(ModelFileError, match="single .npy array") as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)


def test_npz_that_is_a_hostile_pickle_is_never_unpickled(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "model.npz"
    path.write_bytes(pickle.dumps(_Reduce(os.system, _touch(marker))))
    with pytest.raises(ModelFileError) as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)
    assert not marker.exists()


@pytest.mark.parametrize("name, message", [
    ("model.obj", "unsupported file type '.obj'"),
    ("missing.npz", "no such file"),
    ("folder", "is a directory"),
])
def test_not_a_model_file(tmp_path, name, message):
    path = tmp_path / name
    if name == "folder":
        path.mkdir()
    elif name.endswith(".obj"):
        path.write_text("v 0 0 0\n")
    with pytest.raises(ModelFileError, match=message) as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)


# ------------------------------------------------------------------------------------------------
# Object arrays in .npz files are never unpickled
# ------------------------------------------------------------------------------------------------


def _npz_with_object_array(path: Path, key: str, marker: Path) -> None:
    arrays = random_smplx_arrays(**TINY)
    arrays[key] = np.array(_Reduce(os.system, _touch(marker)), dtype=object)
    write_smplx(path, arrays)


def test_object_arrays_in_npz_are_never_read(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "model.npz"
    _npz_with_object_array(path, "part2num", marker)
    with np.load(path, allow_pickle=True) as archive:
        archive["part2num"]
    assert marker.exists(), "the payload must be live, or the test proves nothing"
    marker.unlink()

    out = read_smplx_file(path)
    assert "part2num" not in out and "joint2num" not in out
    assert not marker.exists()


def test_object_array_under_a_wanted_key_is_an_error(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "model.npz"
    _npz_with_object_array(path, "weights", marker)
    with pytest.raises(ModelFileError, match="cannot read key 'weights'") as excinfo:
        read_smplx_file(path)
    _error_message(excinfo, path)
    assert not marker.exists()


# ------------------------------------------------------------------------------------------------
# Fuzzing: damaged files give FmocapError or load, nothing else
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz_sources(tmp_path_factory) -> dict[str, bytes]:
    """Tiny valid files: 3 vertices, 2 faces."""
    folder = tmp_path_factory.mktemp("fuzz")
    arrays = random_smplx_arrays(num_verts=3, num_faces=2, num_shape=20)
    sources = {}
    for name, fmt, options in [("npz", "npz", {}), ("npz-compressed", "npz", {"compressed": True}),
                               ("pkl", "pkl", {"sparse_regressor": True}),
                               ("pkl-py2", "pkl", {"sparse_regressor": True, "py2_style": True})]:
        path = folder / f"{name}.{fmt}"
        write_smplx(path, arrays, fmt=fmt, **options)
        sources[name] = path.read_bytes()
    return sources


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), name=st.sampled_from(["npz", "npz-compressed", "pkl", "pkl-py2"]))
def test_damaged_files_raise_only_fmocap_errors(tmp_path, fuzz_sources, data, name):
    source = bytearray(fuzz_sources[name])
    if data.draw(st.booleans(), label="truncate"):
        damaged = source[: data.draw(st.integers(0, len(source) - 1), label="length")]
    else:
        damaged = source
        for _ in range(data.draw(st.integers(1, 4), label="flips")):
            position = data.draw(st.integers(0, len(source) - 1), label="position")
            damaged[position] = data.draw(st.integers(0, 255), label="byte")
    path = tmp_path / f"damaged.{name.split('-')[0]}"
    path.write_bytes(bytes(damaged))
    try:
        read_smplx_file(path)
    except FmocapError as err:
        assert "\n" not in str(err)
