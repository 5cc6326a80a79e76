"""A restricted unpickler: model files are read without running any code that they name.

Unpickling calls whatever globals the file names, so a hostile `.pkl` runs code on load. `SafeUnpickler`
looks every global up in an allow-list that maps `(module, name)` to OUR OWN replacement object; anything else
raises `UnsafePickleError` when the name is read, before it is ever called. The replacements never hand
pickle-controlled state to numpy's or scipy's own unpicklers:

- numpy arrays are rebuilt from a checked `(shape, dtype, bytes)` triple. The pickled dtype becomes a
  `_DtypeSpec`, not a real `numpy.dtype`, because `numpy.dtype.__setstate__` accepts arbitrary flags, field
  offsets and item sizes (memory unsafety); only plain numeric, bytes and str dtypes are admitted, and an
  object dtype (whose items would be unpickled objects) is refused with `UnsafePickleError`.
- scipy sparse matrices become `PickledSparseMatrix` stubs that keep the pickled index arrays and densify
  with numpy alone (scipy is never imported).
- Admitted callables are `AdmittedGlobal` wrappers, which the pickle's BUILD opcode cannot modify; admitted
  classes define `__setstate__`, so BUILD on the class itself fails instead of setting class attributes.

Plain containers (dict, list, tuple, str, int, float, bool, None) come from pickle opcodes, not globals.

A later loader (torch checkpoints) extends this with `SafeUnpickler(..., allowed={**DEFAULT_ALLOWED, ...},
persistent_load=hook)` or a subclass that sets `ALLOWED` and `FILE_KIND`.
"""

from __future__ import annotations

import os
import pickle
import re
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import IO, Any, ClassVar

import numpy as np

from fmocap_jax.errors import UnsafePickleError

__all__ = [
    "COPYREG_GLOBALS",
    "DEFAULT_ALLOWED",
    "MALFORMED_PICKLE_ERRORS",
    "NUMPY_GLOBALS",
    "PY3_BYTES_GLOBALS",
    "SPARSE_GLOBALS",
    "AdmittedGlobal",
    "CooMatrix",
    "CscMatrix",
    "CsrMatrix",
    "PickledArray",
    "PickleRefusal",
    "PickledSparseMatrix",
    "SafeUnpickler",
    "safe_load_pickle",
]

MALFORMED_PICKLE_ERRORS: tuple[type[Exception], ...] = (
    pickle.UnpicklingError,
    EOFError,
    ValueError,
    TypeError,
    AttributeError,
    IndexError,
    KeyError,
    OverflowError,
    MemoryError,  # a corrupt length field makes the unpickler allocate the claimed size first
)
"""What a truncated or corrupt pickle raises inside `SafeUnpickler.load`; callers turn these into one line."""


class PickleRefusal(Exception):
    """Raised by an admitted global's replacement (here, or in a format built on `SafeUnpickler` such as
    `torch_checkpoint`) when the pickle misuses it; `SafeUnpickler.load` reports it as
    `UnsafePickleError`, so it never reaches a caller of `load`."""


class AdmittedGlobal:
    """The stand-in for an admitted function: calls `fn`, and cannot be modified by the pickle.

    Args:
        qualname: the global's dotted name, for messages (e.g. `'numpy.dtype'`).
        fn: our replacement, called with the pickle's positional arguments.
    """

    __slots__ = ("_fn", "qualname")

    def __init__(self, qualname: str, fn: Callable[..., Any]):
        self.qualname = qualname
        self._fn = fn

    def __call__(self, *args: Any) -> Any:
        return self._fn(*args)

    def __setstate__(self, state: Any) -> None:
        raise PickleRefusal(f"it tries to modify the global '{self.qualname}'")

    def __repr__(self) -> str:
        return f"AdmittedGlobal({self.qualname!r})"


# --------------------------------------------------------------------------------------------------
# numpy arrays, dtypes and scalars
# --------------------------------------------------------------------------------------------------

_ADMITTED_DTYPE_KINDS = frozenset("biufcSU")  # bool, int, uint, float, complex, bytes, str
_DTYPE_SPEC = re.compile(r"[A-Za-z?][0-9]*")
_BYTEORDERS = frozenset("<>|=")


def _text(value: Any, what: str) -> str:
    """A pickled string as `str`: Python 3 writes str, Python 2 (loaded as 'bytes') writes bytes."""
    if isinstance(value, bytes):
        return value.decode("ascii")
    if isinstance(value, str):
        return value
    raise ValueError(f"{what} is a {type(value).__name__}, expected a string")


def _raw_bytes(value: Any, what: str) -> bytes | bytearray:
    """Array data as bytes; Python 2 strings arrive decoded as latin1 and are encoded back losslessly."""
    if isinstance(value, str):
        return value.encode("latin1")
    if isinstance(value, (bytes, bytearray)):
        return value
    raise ValueError(f"{what} is a {type(value).__name__}, expected bytes")


def _shape(value: Any, what: str) -> tuple[int, ...]:
    if not (isinstance(value, tuple) and all(type(n) is int and n >= 0 for n in value)):
        raise ValueError(f"{what} {value!r} is not a tuple of non-negative ints")
    return value


class _DtypeSpec:
    """What `numpy.dtype(spec, align, copy)` and its BUILD state describe, checked before numpy sees it.

    Args:
        spec: numpy's pickled type string, `kind + itemsize` (e.g. `'f8'`, `'u4'`, `'U3'`).
        align, copy: numpy's flags, which plain dtypes do not use.
    """

    __slots__ = ("dtype",)

    def __init__(self, spec: Any, align: Any = False, copy: Any = False):
        del align, copy
        spec = _text(spec, "a dtype spec")
        if not _DTYPE_SPEC.fullmatch(spec):
            raise ValueError(f"unsupported numpy dtype spec {spec!r}")
        dtype = np.dtype(spec)
        if dtype.hasobject:
            raise PickleRefusal("it holds an array of numpy dtype object, whose items are arbitrary objects")
        if dtype.kind not in _ADMITTED_DTYPE_KINDS:
            raise ValueError(f"unsupported numpy dtype {dtype}")
        self.dtype = dtype

    def __setstate__(self, state: Any) -> None:
        """Applies numpy's dtype state `(version, byteorder, subarray, names, fields, elsize, align, flags)`.

        Only the byte order is taken; the flags are numpy's own for the spec, never the pickle's.
        """
        if not (isinstance(state, tuple) and len(state) in (8, 9) and state[0] in (3, 4)):
            raise ValueError("unsupported numpy dtype state")
        _, byteorder, subarray, names, fields, elsize = state[:6]
        metadata = state[8] if len(state) == 9 else None
        if subarray is not None or names is not None or fields is not None or metadata is not None:
            raise ValueError("structured, subarray and metadata numpy dtypes are not supported")
        byteorder = _text(byteorder, "a dtype byte order")
        if byteorder not in _BYTEORDERS:
            raise ValueError(f"invalid numpy byte order {byteorder!r}")
        dtype = self.dtype.newbyteorder(byteorder) if byteorder in "<>" else self.dtype
        if elsize not in (-1, dtype.itemsize):
            raise ValueError(f"numpy dtype state gives item size {elsize!r} for {dtype}")
        self.dtype = dtype


def _dtype_of(spec: Any) -> np.dtype:
    if not isinstance(spec, _DtypeSpec):
        raise ValueError(f"expected a pickled numpy.dtype, got a {type(spec).__name__}")
    return spec.dtype


class PickledArray(np.ndarray):
    """The arrays that a pickle yields: an `np.ndarray` whose `__setstate__` checks the pickled state.

    `np.asarray(a)` gives a plain `np.ndarray` view.
    """

    __slots__ = ()

    def __setstate__(self, state: Any) -> None:
        """Applies ndarray state `([version,] shape, dtype, is_fortran, data)`, checked first."""
        if not (isinstance(state, tuple) and len(state) in (4, 5)):
            raise ValueError("unsupported numpy array state")
        shape, spec, is_fortran, data = state[-4:]
        shape = _shape(shape, "array shape")
        dtype = _dtype_of(spec)
        data = _raw_bytes(data, "array data")
        if len(data) != dtype.itemsize * int(np.prod(shape, dtype=object)):
            raise ValueError(f"array data of {len(data)} bytes does not fit shape {shape} of {dtype}")
        np.ndarray.__setstate__(self, (1, shape, dtype, bool(is_fortran), bytes(data)))


def _refuse_ndarray_call(*args: Any) -> None:
    raise PickleRefusal("it calls numpy.ndarray, which a pickle may only name as the type for _reconstruct")


_NDARRAY = AdmittedGlobal("numpy.ndarray", _refuse_ndarray_call)


def _reconstruct(subtype: Any, shape: Any, typecode: Any) -> PickledArray:
    """Replaces `numpy.core.multiarray._reconstruct(ndarray, (0,), b'b')`: an empty array for BUILD."""
    if subtype is not _NDARRAY:
        raise PickleRefusal("it asks numpy _reconstruct for a type other than numpy.ndarray")
    _shape(shape, "array shape")
    if not isinstance(typecode, (str, bytes)):
        raise ValueError("numpy _reconstruct typecode is not a string")
    return np.ndarray.__new__(PickledArray, (0,), np.int8)


def _frombuffer(buffer: Any, spec: Any, shape: Any, order: Any) -> PickledArray:
    """Replaces `numpy.core.numeric._frombuffer`, which protocol-5 pickles of arrays call."""
    dtype = _dtype_of(spec)
    shape = _shape(shape, "array shape")
    order = _text(order, "array order")
    if order not in ("C", "F"):
        raise ValueError(f"invalid array order {order!r}")
    data = _raw_bytes(buffer, "array data")
    array = np.frombuffer(data, dtype=dtype).reshape(shape, order=order)
    return array.copy(order="K").view(PickledArray)


def _scalar(spec: Any, data: Any) -> np.generic:
    """Replaces `numpy.core.multiarray.scalar(dtype, bytes)`, how numpy scalars pickle."""
    dtype = _dtype_of(spec)
    data = _raw_bytes(data, "scalar data")
    if len(data) != dtype.itemsize:
        raise ValueError(f"scalar data of {len(data)} bytes does not fit {dtype}")
    return np.frombuffer(bytes(data), dtype=dtype)[0]


def _codecs_encode(text: Any, encoding: Any) -> bytes:
    """Replaces `_codecs.encode(str, 'latin1')`, how Python 3 writes bytes in protocols 0-2."""
    if not (isinstance(text, str) and encoding in ("latin1", "latin-1")):
        raise PickleRefusal("it calls _codecs.encode other than as Python 3 does to write bytes")
    return text.encode("latin1")


def _empty_bytes(*args: Any) -> bytes:
    """Replaces `builtins.bytes()`, how Python 3 writes `b''` (an empty array's data) in protocols 0-2."""
    if args:
        raise PickleRefusal("it calls builtins.bytes with arguments")
    return b""


_NUMPY_MODULES = ("numpy.core", "numpy._core")

NUMPY_GLOBALS: Mapping[tuple[str, str], object] = MappingProxyType({
    ("numpy", "ndarray"): _NDARRAY,
    ("numpy", "dtype"): AdmittedGlobal("numpy.dtype", _DtypeSpec),
    **{(f"{m}.multiarray", "_reconstruct"): AdmittedGlobal(f"{m}.multiarray._reconstruct", _reconstruct)
       for m in _NUMPY_MODULES},
    **{(f"{m}.multiarray", "scalar"): AdmittedGlobal(f"{m}.multiarray.scalar", _scalar)
       for m in _NUMPY_MODULES},
    **{(f"{m}.numeric", "_frombuffer"): AdmittedGlobal(f"{m}.numeric._frombuffer", _frombuffer)
       for m in _NUMPY_MODULES},
})
"""numpy arrays, dtypes and scalars as numpy 1.x/2.x write them with pickle protocols 0-5."""

PY3_BYTES_GLOBALS: Mapping[tuple[str, str], object] = MappingProxyType({
    ("_codecs", "encode"): AdmittedGlobal("_codecs.encode", _codecs_encode),
    ("builtins", "bytes"): AdmittedGlobal("builtins.bytes", _empty_bytes),
    ("__builtin__", "bytes"): AdmittedGlobal("builtins.bytes", _empty_bytes),
})
"""How Python 3 writes bytes objects in protocols 0-2 (files re-saved by Python 3)."""


# --------------------------------------------------------------------------------------------------
# scipy sparse matrices
# --------------------------------------------------------------------------------------------------


def _index_array(value: Any, what: str) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 1 or array.dtype.kind not in "iu":
        raise ValueError(f"sparse {what} is not a 1-d integer array")
    return array.astype(np.int64)


class PickledSparseMatrix:
    """A pickled `scipy.sparse` matrix: its shape and entries, densified with numpy alone.

    Attributes:
        shape: `(rows, cols)`.
    """

    __slots__ = ("_cols", "_data", "_rows", "shape")
    FORMAT: ClassVar[str]

    def __setstate__(self, state: Any) -> None:
        """Reads scipy's state dict: `_shape` (or `shape`), `data` and the format's index arrays."""
        if not isinstance(state, dict):
            raise ValueError(f"pickled {self.FORMAT} matrix state is not a dict")
        shape = _shape(state.get("_shape", state.get("shape")), f"{self.FORMAT} matrix shape")
        if len(shape) != 2:
            raise ValueError(f"{self.FORMAT} matrix shape {shape} is not 2-d")
        data = np.asarray(state.get("data"))
        if data.ndim != 1 or data.dtype.kind not in "biuf":
            raise ValueError(f"{self.FORMAT} matrix data is not a 1-d real array")
        rows, cols = self._coordinates(state, shape, len(data))
        if (rows.size and (rows.min() < 0 or rows.max() >= shape[0])) or (
                cols.size and (cols.min() < 0 or cols.max() >= shape[1])):
            raise ValueError(f"{self.FORMAT} matrix indices fall outside its shape {shape}")
        self.shape, self._rows, self._cols, self._data = shape, rows, cols, data

    def _coordinates(self, state: dict, shape: tuple[int, int], nnz: int) -> tuple[np.ndarray, np.ndarray]:
        """The `(rows, cols)` of the `nnz` entries, each of shape `(nnz,)`."""
        raise NotImplementedError

    def toarray(self) -> np.ndarray:
        """The dense matrix: shape `self.shape`, the data's dtype, repeated entries added (as scipy does)."""
        try:
            rows, cols, data = self._rows, self._cols, self._data
        except AttributeError:
            raise ValueError(f"pickled {self.FORMAT} matrix has no state") from None
        dense = np.zeros(self.shape, dtype=data.dtype)
        np.add.at(dense, (rows, cols), data)
        return dense


class _CompressedMatrix(PickledSparseMatrix):
    """CSC / CSR: `indptr` (shape `(major + 1,)`) splits `indices` and `data` by column / row."""

    __slots__ = ()
    MAJOR_AXIS: ClassVar[int]

    def _coordinates(self, state: dict, shape: tuple[int, int], nnz: int) -> tuple[np.ndarray, np.ndarray]:
        indices = _index_array(state.get("indices"), "indices")
        indptr = _index_array(state.get("indptr"), "indptr")
        num_major = shape[self.MAJOR_AXIS]
        if len(indptr) != num_major + 1 or indptr[0] != 0 or indptr[-1] != nnz or len(indices) != nnz:
            raise ValueError(f"{self.FORMAT} matrix indptr does not match its shape and data")
        counts = np.diff(indptr)
        if (counts < 0).any():
            raise ValueError(f"{self.FORMAT} matrix indptr decreases")
        major = np.repeat(np.arange(num_major), counts)
        return (indices, major) if self.MAJOR_AXIS == 1 else (major, indices)


class CscMatrix(_CompressedMatrix):
    """`scipy.sparse.csc_matrix` / `csc_array` (the official .pkl files' `J_regressor`)."""

    __slots__ = ()
    FORMAT = "csc"
    MAJOR_AXIS = 1


class CsrMatrix(_CompressedMatrix):
    """`scipy.sparse.csr_matrix` / `csr_array`."""

    __slots__ = ()
    FORMAT = "csr"
    MAJOR_AXIS = 0


class CooMatrix(PickledSparseMatrix):
    """`scipy.sparse.coo_matrix` / `coo_array`: `coords = (row, col)` (scipy >= 1.13) or `row`, `col`."""

    __slots__ = ()
    FORMAT = "coo"

    def _coordinates(self, state: dict, shape: tuple[int, int], nnz: int) -> tuple[np.ndarray, np.ndarray]:
        coords = state.get("coords", (state.get("row"), state.get("col")))
        if not (isinstance(coords, tuple) and len(coords) == 2):
            raise ValueError("coo matrix coords are not a (row, col) pair")
        rows, cols = (_index_array(c, name) for c, name in zip(coords, ("row", "col")))
        if len(rows) != nnz or len(cols) != nnz:
            raise ValueError("coo matrix row, col and data differ in length")
        return rows, cols


_SPARSE_CLASSES = (CscMatrix, CsrMatrix, CooMatrix)

SPARSE_GLOBALS: Mapping[tuple[str, str], object] = MappingProxyType({
    (f"scipy.sparse.{prefix}{cls.FORMAT}", f"{cls.FORMAT}_{kind}"): cls
    for cls in _SPARSE_CLASSES for prefix in ("", "_") for kind in ("matrix", "array")
})
"""Sparse matrices in their scipy < 1.8 (`scipy.sparse.csc`) and later (`scipy.sparse._csc`) modules."""


def _reconstructor(cls: Any, base: Any, state: Any) -> PickledSparseMatrix:
    """Replaces `copyreg._reconstructor(cls, object, None)`, how protocols 0-1 create our stub classes."""
    if not (cls in _SPARSE_CLASSES and base is object and state is None):
        raise PickleRefusal("it calls copyreg._reconstructor for something other than a sparse matrix")
    return object.__new__(cls)


COPYREG_GLOBALS: Mapping[tuple[str, str], object] = MappingProxyType({
    ("copy_reg", "_reconstructor"): AdmittedGlobal("copyreg._reconstructor", _reconstructor),
    ("copyreg", "_reconstructor"): AdmittedGlobal("copyreg._reconstructor", _reconstructor),
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
})
"""What protocols 0-1 pickles of new-style classes name (Python 2 and 3 spellings)."""

DEFAULT_ALLOWED: Mapping[tuple[str, str], object] = MappingProxyType({
    **NUMPY_GLOBALS, **PY3_BYTES_GLOBALS, **SPARSE_GLOBALS, **COPYREG_GLOBALS,
})
"""Every global an SMPL-X model pickle needs (Python 2 or 3, numpy 1.x or 2.x, protocols 0-5)."""


# --------------------------------------------------------------------------------------------------
# The unpickler
# --------------------------------------------------------------------------------------------------


class SafeUnpickler(pickle.Unpickler):
    """`pickle.Unpickler` that admits only allow-listed globals, each mapped to a safe replacement.

    Args:
        file: a binary file object.
        allowed: the whole allow-list, `(module, name) -> replacement`; defaults to the class's `ALLOWED`.
            To extend it, pass `{**DEFAULT_ALLOWED, (module, name): replacement}`. A replacement must not
            run code the pickle chooses; wrap functions in `AdmittedGlobal`.
        persistent_load: hook for persistent ids (torch checkpoints); without one they are refused.
        encoding: how Python 2 8-bit strings are decoded; `'latin1'` keeps numpy data bytes intact.
        source: the file's name for messages; defaults to `file.name`.
    """

    ALLOWED: ClassVar[Mapping[tuple[str, str], object]] = DEFAULT_ALLOWED
    FILE_KIND: ClassVar[str] = "a model file"

    def __init__(
        self,
        file: IO[bytes],
        *,
        allowed: Mapping[tuple[str, str], object] | None = None,
        persistent_load: Callable[[Any], Any] | None = None,
        encoding: str = "latin1",
        source: str | None = None,
    ):
        super().__init__(file, encoding=encoding)
        self._allowed = self.ALLOWED if allowed is None else allowed
        self._persistent_hook = persistent_load
        self._source = source if source is not None else str(getattr(file, "name", "<pickle stream>"))

    def _refuse(self, reason: str) -> UnsafePickleError:
        return UnsafePickleError(f"{self._source}: refused to unpickle: {reason}")

    def find_class(self, module: str, name: str) -> object:
        """The replacement for `module.name`; anything not allow-listed is refused before use."""
        try:
            return self._allowed[(module, name)]
        except KeyError:
            raise self._refuse(
                f"it names the global '{module}.{name}', which {self.FILE_KIND} never holds") from None

    def persistent_load(self, pid: Any) -> Any:
        """Resolves a persistent id with the hook given, if any."""
        if self._persistent_hook is None:
            raise self._refuse(f"it holds a persistent id, which {self.FILE_KIND} never holds")
        return self._persistent_hook(pid)

    def load(self) -> Any:
        """Unpickles the file; `UnsafePickleError` if it names or misuses anything not admitted."""
        try:
            return super().load()
        except PickleRefusal as refusal:
            raise self._refuse(str(refusal)) from None


def safe_load_pickle(
    path_or_file: str | os.PathLike[str] | IO[bytes],
    *,
    allowed: Mapping[tuple[str, str], object] | None = None,
    encoding: str = "latin1",
    persistent_load: Callable[[Any], Any] | None = None,
) -> Any:
    """Unpickles a file with `SafeUnpickler`.

    Args:
        path_or_file: a path, or a binary file object.
        allowed: the allow-list (see `SafeUnpickler`); `DEFAULT_ALLOWED` when None.
        encoding: decoding of Python 2 8-bit strings.
        persistent_load: hook for persistent ids; they are refused without one.

    Returns:
        The unpickled object. Arrays are `PickledArray` (an `np.ndarray` subclass), sparse matrices
        `PickledSparseMatrix`.

    Raises:
        UnsafePickleError: the file names a global outside `allowed` or misuses an admitted one.
        MALFORMED_PICKLE_ERRORS: the file is truncated or corrupt.
        OSError: the file cannot be opened.
    """
    options = dict(allowed=allowed, encoding=encoding, persistent_load=persistent_load)
    if isinstance(path_or_file, (str, os.PathLike)):
        with open(path_or_file, "rb") as file:
            return SafeUnpickler(file, source=os.fspath(path_or_file), **options).load()
    return SafeUnpickler(path_or_file, **options).load()
