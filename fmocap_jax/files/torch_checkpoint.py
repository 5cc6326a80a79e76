"""Reading PyTorch checkpoints (`.pth` / `.pt`) into numpy arrays, without importing torch.

`torch.load` unpickles the file with the full pickle machinery, so a hostile checkpoint runs code on load.
`load_torch_checkpoint` reads the pickle with `SafeUnpickler` instead. It admits only the globals that
tensors and plain containers need, each mapped to our own replacement:

- `torch._utils._rebuild_tensor_v2`, `_rebuild_tensor`: a tensor view `(storage, offset, size, stride)`,
  checked against the storage's bounds and copied out as a numpy array;
- `torch._utils._rebuild_parameter`: an `nn.Parameter` becomes its array;
- `torch.<Type>Storage` (Float, Double, Half, BFloat16, Long, Int, Short, Char, Byte, Bool, ComplexFloat,
  ComplexDouble) and `torch.UntypedStorage` (bytes): markers naming the storage's dtype, never called;
- `collections.OrderedDict`: a plain dict (a state_dict's `_metadata` attribute is dropped);
- `torch.device`: its string, e.g. `'cpu'`, `'cuda:0'`;
- the numpy globals of `safe_pickle.NUMPY_GLOBALS` / `PY3_BYTES_GLOBALS` (numpy arrays and scalars saved
  inside a checkpoint, e.g. metadata).

Anything else the pickle names (`os.system`, `builtins.eval`, a pickled `nn.Module` class, quantized or sparse
tensors, `torch._tensor._rebuild_from_type_v2` for tensor subclasses) raises `UnsafePickleError` when the
name is read, before anything is called. Storages are resolved through the unpickler's persistent-id hook.

Both file formats of `torch.save` are read:

- the zip archive (torch >= 1.6 default): `<top>/data.pkl`, one `<top>/data/<key>` entry of raw bytes per
  storage, and `<top>/byteorder` (`little` when absent);
- the legacy format (`_use_new_zipfile_serialization=False`): consecutive pickles of the magic number,
  the protocol version (1001) and a sys-info dict, then the object pickle, then the sorted list of storage
  keys, then for each key in that order an 8-byte little-endian element count and the storage's bytes
  (always little-endian).

The older tar format (torch < 0.4) and TorchScript archives are refused as unknown formats.

bfloat16 tensors become float32 (exactly: numpy has no bfloat16, and every bfloat16 is a float32 whose low
16 bits are zero). Arrays are copies in the tensor's memory order (C, Fortran or permuted); tensors that
shared a storage no longer share memory.
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping
from types import MappingProxyType
from typing import IO, Any

import numpy as np

from fmocap_jax.errors import CheckpointError, UnsafePickleError
from fmocap_jax.files.safe_pickle import (
    MALFORMED_PICKLE_ERRORS,
    NUMPY_GLOBALS,
    PY3_BYTES_GLOBALS,
    AdmittedGlobal,
    PickleRefusal,
    SafeUnpickler,
)

__all__ = [
    "TORCH_GLOBALS",
    "TorchCheckpointUnpickler",
    "flatten_state_dict",
    "load_torch_checkpoint",
    "state_dict_from_checkpoint",
    "strip_prefix",
]

try:
    from lzma import LZMAError

    _LZMA_ERRORS: tuple[type[Exception], ...] = (LZMAError,)
except ImportError:  # Python built without lzma: zipfile then refuses LZMA entries with NotImplementedError
    _LZMA_ERRORS = ()

_LEGACY_MAGIC_NUMBER = 0x1950A86A20F9469CFC6C
_LEGACY_PROTOCOL_VERSION = 1001
_ZIP_MAGIC = b"PK\x03\x04"
_PICKLE_PROTO = 0x80  # the PROTO opcode that every binary pickle (protocol >= 2) starts with


# --------------------------------------------------------------------------------------------------
# Storages and tensors
# --------------------------------------------------------------------------------------------------


class _StorageType:
    """A `torch.<Type>Storage` class as named in a persistent id: only the dtype it stands for."""

    __slots__ = ("dtype", "name")

    def __init__(self, name: str, dtype: str):
        self.name = name
        self.dtype = dtype  # numpy spec, or 'bfloat16'

    @property
    def itemsize(self) -> int:
        return 2 if self.dtype == "bfloat16" else np.dtype(self.dtype).itemsize

    def __setstate__(self, state: Any) -> None:
        raise PickleRefusal(f"it tries to modify the global '{self.name}'")

    def __repr__(self) -> str:
        return f"_StorageType({self.name!r})"


_STORAGE_DTYPES = {
    "FloatStorage": "f4", "DoubleStorage": "f8", "HalfStorage": "f2", "BFloat16Storage": "bfloat16",
    "LongStorage": "i8", "IntStorage": "i4", "ShortStorage": "i2", "CharStorage": "i1",
    "ByteStorage": "u1", "BoolStorage": "?", "ComplexFloatStorage": "c8", "ComplexDoubleStorage": "c16",
    "UntypedStorage": "u1",
}


def _decode_storage(raw: bytes | bytearray | memoryview, storage_type: _StorageType, little: bool) -> np.ndarray:
    """A storage's bytes as a 1-d native-endian array (bfloat16 -> float32, bool sanitised to 0/1)."""
    order = "<" if little else ">"
    if storage_type.dtype == "bfloat16":
        bits = np.frombuffer(raw, dtype=order + "u2").astype(np.uint32) << np.uint32(16)
        return bits.view(np.float32)
    if storage_type.dtype == "?":
        return np.frombuffer(raw, dtype=np.uint8) != 0
    dtype = np.dtype(storage_type.dtype).newbyteorder(order)
    return np.frombuffer(raw, dtype=dtype).astype(dtype.newbyteorder("="), copy=False)


class _Storage:
    """A storage named by a persistent id; `array` is its 1-d data once read."""

    __slots__ = ("array", "key", "numel", "storage_type")

    def __init__(self, key: str, storage_type: _StorageType, numel: int):
        self.key, self.storage_type, self.numel = key, storage_type, numel
        self.array: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        raise PickleRefusal("it tries to modify a storage")

    def data(self) -> np.ndarray:
        if self.array is None:
            raise ValueError(f"storage {self.key!r} has no data in the file")
        return self.array


class _StorageView:
    """A legacy view `(view_key, offset, size)` into a root storage (torch < 0.4 wrote these)."""

    __slots__ = ("offset", "root", "size")

    def __init__(self, root: _Storage, offset: int, size: int):
        self.root, self.offset, self.size = root, offset, size

    def __setstate__(self, state: Any) -> None:
        raise PickleRefusal("it tries to modify a storage")

    @property
    def storage_type(self) -> _StorageType:
        return self.root.storage_type

    def data(self) -> np.ndarray:
        base = self.root.data()
        if self.offset + self.size > len(base):
            raise ValueError(f"a view of storage {self.root.key!r} reaches past its end")
        return base[self.offset:self.offset + self.size]


def _int_tuple(value: Any, what: str) -> tuple[int, ...]:
    if not (isinstance(value, tuple) and all(type(n) is int for n in value)):
        raise ValueError(f"tensor {what} {value!r} is not a tuple of ints")
    return value


class _PendingTensor:
    """What `_rebuild_tensor_v2` describes; turned into an array once every storage has been read."""

    __slots__ = ("offset", "size", "storage", "stride")

    def __init__(self, storage: Any, offset: Any, size: Any, stride: Any):
        if not isinstance(storage, (_Storage, _StorageView)):
            raise PickleRefusal("it rebuilds a tensor from something other than a storage")
        if type(offset) is not int or offset < 0:
            raise ValueError(f"tensor storage offset {offset!r} is not a non-negative int")
        size, stride = _int_tuple(size, "size"), _int_tuple(stride, "stride")
        if len(size) != len(stride) or any(n < 0 for n in size) or any(s < 0 for s in stride):
            raise ValueError(f"tensor size {size} and stride {stride} do not match or are negative")
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride

    def __setstate__(self, state: Any) -> None:
        raise PickleRefusal("it tries to modify a tensor")

    def to_array(self) -> np.ndarray:
        base = self.storage.data()
        if 0 in self.size:
            return np.zeros(self.size, dtype=base.dtype)
        last = self.offset + sum((n - 1) * s for n, s in zip(self.size, self.stride))
        if last >= len(base):
            raise ValueError(f"a tensor of size {self.size} reaches past the end of its storage")
        view = np.lib.stride_tricks.as_strided(
            base[self.offset:], shape=self.size,
            strides=tuple(s * base.itemsize for s in self.stride), writeable=False)
        return np.array(view, order="K")


def _rebuild_tensor_v2(storage: Any, offset: Any, size: Any, stride: Any, requires_grad: Any = False,
                       backward_hooks: Any = None, metadata: Any = None) -> _PendingTensor:
    """Replaces `torch._utils._rebuild_tensor_v2`; gradients, hooks and metadata are dropped."""
    del requires_grad, backward_hooks, metadata
    return _PendingTensor(storage, offset, size, stride)


def _rebuild_tensor(storage: Any, offset: Any, size: Any, stride: Any) -> _PendingTensor:
    """Replaces `torch._utils._rebuild_tensor` (older torch)."""
    return _PendingTensor(storage, offset, size, stride)


def _rebuild_parameter(data: Any, requires_grad: Any = False, backward_hooks: Any = None) -> _PendingTensor:
    """Replaces `torch._utils._rebuild_parameter`: a Parameter is its tensor."""
    if not isinstance(data, _PendingTensor):
        raise PickleRefusal("it rebuilds a Parameter from something other than a tensor")
    return data


class _PickledDict(dict):
    """What `collections.OrderedDict` yields: a dict that ignores the pickled instance attributes."""

    __slots__ = ()

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise ValueError("OrderedDict state is not a dict")


def _ordered_dict(*args: Any) -> _PickledDict:
    """Replaces `collections.OrderedDict()` / `OrderedDict([(key, value), ...])` (protocols 0-1)."""
    if len(args) > 1:
        raise ValueError("OrderedDict called with more than one argument")
    result = _PickledDict()
    for item in args[0] if args else ():
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise ValueError("OrderedDict items are not pairs")
        result[item[0]] = item[1]
    return result


def _device(kind: Any, index: Any = None) -> str:
    """Replaces `torch.device(...)`: its string."""
    if not isinstance(kind, str) or not (index is None or type(index) is int):
        raise ValueError("torch.device arguments are not (str[, int])")
    return kind if index is None else f"{kind}:{index}"


def _admit(module: str, name: str, fn: Callable[..., Any]) -> tuple[tuple[str, str], AdmittedGlobal]:
    return (module, name), AdmittedGlobal(f"{module}.{name}", fn)


TORCH_GLOBALS: Mapping[tuple[str, str], object] = MappingProxyType({
    **dict([
        _admit("torch._utils", "_rebuild_tensor_v2", _rebuild_tensor_v2),
        _admit("torch._utils", "_rebuild_tensor", _rebuild_tensor),
        _admit("torch._utils", "_rebuild_parameter", _rebuild_parameter),
        _admit("collections", "OrderedDict", _ordered_dict),
        _admit("torch", "device", _device),
    ]),
    **{("torch", name): _StorageType(f"torch.{name}", dtype) for name, dtype in _STORAGE_DTYPES.items()},
    **NUMPY_GLOBALS,
    **PY3_BYTES_GLOBALS,
})
"""Every global a checkpoint of tensors, plain containers and numpy metadata needs."""


class TorchCheckpointUnpickler(SafeUnpickler):
    """`SafeUnpickler` admitting `TORCH_GLOBALS`; pass the storage hook as `persistent_load`."""

    ALLOWED = TORCH_GLOBALS
    FILE_KIND = "a PyTorch checkpoint of tensors"


class _StorageTable:
    """The persistent-id hook: one `_Storage` per key, data filled by `read` (zip) or later (legacy)."""

    def __init__(self, read: Callable[[str, _StorageType, int], np.ndarray] | None = None):
        self.storages: dict[str, _Storage] = {}
        self._views: dict[str, _StorageView] = {}
        self._read = read

    def __call__(self, pid: Any) -> _Storage | _StorageView:
        if not (isinstance(pid, tuple) and pid):
            raise ValueError("a persistent id is not a tuple")
        typename = pid[0].decode("ascii") if isinstance(pid[0], bytes) else pid[0]
        if typename != "storage":
            raise PickleRefusal(f"it holds a persistent id of type {typename!r} (e.g. a pickled nn.Module)")
        if len(pid) == 5:
            (_, storage_type, key, location, numel), view = pid, None
        elif len(pid) == 6:
            _, storage_type, key, location, numel, view = pid
        else:
            raise ValueError(f"a storage persistent id has {len(pid)} fields")
        if not isinstance(storage_type, _StorageType):
            raise PickleRefusal("a storage persistent id names something other than a storage type")
        key = key.decode("ascii") if isinstance(key, bytes) else key
        if not (isinstance(key, str) and isinstance(location, (str, bytes)) and type(numel) is int
                and numel >= 0):
            raise ValueError("a storage persistent id is malformed")
        storage = self.storages.get(key)
        if storage is None:
            storage = self.storages[key] = _Storage(key, storage_type, numel)
            if self._read is not None:
                storage.array = self._read(key, storage_type, numel)
        elif storage.storage_type is not storage_type:
            raise ValueError(f"storage {key!r} is named with two dtypes")
        if view is None:
            return storage
        if not (isinstance(view, tuple) and len(view) == 3 and all(type(v) is int for v in view[1:])):
            raise ValueError("a storage view is malformed")
        view_key, offset, size = view
        if view_key not in self._views:
            self._views[view_key] = _StorageView(storage, offset, size)
        return self._views[view_key]


# --------------------------------------------------------------------------------------------------
# Resolving the unpickled tree
# --------------------------------------------------------------------------------------------------


def _materialize(obj: Any, memo: dict[int, Any]) -> Any:
    """Tensors -> arrays, `_PickledDict` -> dict, `PickledArray` -> ndarray; shared objects stay shared."""
    key = id(obj)
    if key in memo:
        return memo[key]
    if isinstance(obj, _PendingTensor):
        result: Any = obj.to_array()
    elif isinstance(obj, (_Storage, _StorageView)):
        result = np.array(obj.data())
    elif isinstance(obj, np.ndarray):
        result = np.asarray(obj)
    elif isinstance(obj, dict):
        result = memo[key] = {}
        for k, v in obj.items():
            result[_materialize(k, memo)] = _materialize(v, memo)
        return result
    elif isinstance(obj, list):
        result = memo[key] = []
        result.extend(_materialize(v, memo) for v in obj)
        return result
    elif isinstance(obj, tuple):
        result = tuple(_materialize(v, memo) for v in obj)
    else:
        return obj
    memo[key] = result
    return result


# --------------------------------------------------------------------------------------------------
# The two file formats
# --------------------------------------------------------------------------------------------------


def _load_zip(path: str) -> Any:
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        pickles = [n for n in names if n.count("/") == 1 and n.endswith("/data.pkl")]
        if len(pickles) != 1:
            kind = "a TorchScript archive" if any(n.endswith("/constants.pkl") for n in names) else \
                "a zip archive"
            raise CheckpointError(f"{path}: {kind} without a single '<top>/data.pkl': not a torch.save checkpoint")
        top = pickles[0][: -len("/data.pkl")]
        byteorder = f"{top}/byteorder"
        little = True
        if byteorder in names:
            mark = archive.read(byteorder)
            if mark not in (b"little", b"big"):
                raise ValueError(f"unknown byte order mark {mark[:16]!r}")
            little = mark == b"little"

        def read(key: str, storage_type: _StorageType, numel: int) -> np.ndarray:
            name = f"{top}/data/{key}"
            try:
                info = archive.getinfo(name)
            except KeyError:
                raise ValueError(f"storage {key!r} is missing from the archive") from None
            if info.file_size != numel * storage_type.itemsize:
                raise ValueError(f"storage {key!r} holds {info.file_size} bytes, not {numel} of "
                                 f"{storage_type.name}")
            return _decode_storage(archive.read(info), storage_type, little)

        with archive.open(pickles[0]) as file:
            obj = TorchCheckpointUnpickler(file, persistent_load=_StorageTable(read), source=path).load()
        return _materialize(obj, {})


def _plain_pickle(file: IO[bytes], path: str) -> Any:
    """One of the legacy format's bookkeeping pickles: plain values only."""
    return SafeUnpickler(file, allowed={}, source=path).load()


def _load_legacy(file: IO[bytes], path: str) -> Any:
    if _plain_pickle(file, path) != _LEGACY_MAGIC_NUMBER:
        raise CheckpointError(f"{path}: a pickle, but not a PyTorch checkpoint (no torch magic number)")
    version = _plain_pickle(file, path)
    if version != _LEGACY_PROTOCOL_VERSION:
        raise CheckpointError(f"{path}: unsupported legacy PyTorch checkpoint protocol {version!r}")
    if not isinstance(_plain_pickle(file, path), dict):
        raise ValueError("the sys-info record is not a dict")
    table = _StorageTable()
    obj = TorchCheckpointUnpickler(file, persistent_load=table, source=path).load()
    keys = _plain_pickle(file, path)
    if not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
        raise ValueError("the storage key list is malformed")
    end = os.fstat(file.fileno()).st_size
    for key in keys:
        storage = table.storages.get(key)
        if storage is None:
            raise ValueError(f"storage {key!r} is listed but never used")
        (numel,) = struct.unpack("<q", _read_exactly(file, 8))
        if numel != storage.numel:
            raise ValueError(f"storage {key!r} holds {numel} elements, its tensors say {storage.numel}")
        nbytes = numel * storage.storage_type.itemsize
        if nbytes > end - file.tell():
            raise EOFError(f"the file ends inside storage {key!r}")
        raw = _read_exactly(file, nbytes)
        storage.array = _decode_storage(raw, storage.storage_type, little=True)
    return _materialize(obj, {})


def _read_exactly(file: IO[bytes], size: int) -> bytes:
    data = file.read(size)
    if len(data) != size:
        raise EOFError("the file ends inside the storage data")
    return data


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def load_torch_checkpoint(path: str | os.PathLike[str]) -> dict | Any:
    """Reads a `torch.save` file (zip or legacy format) without torch and without running its code.

    Args:
        path: the `.pth` / `.pt` file.

    Returns:
        The saved object with every tensor (and Parameter) as an `np.ndarray` of its dtype and shape
        (bfloat16 -> float32), `OrderedDict` as `dict`, `torch.device` as its string; other plain Python
        containers and scalars unchanged. Usually a dict (a state_dict, or a training checkpoint).

    Raises:
        UnsafePickleError: the pickle names a global that `TORCH_GLOBALS` does not admit (nothing is run).
        CheckpointError: the file is missing, a directory, unreadable, truncated, corrupt, or in an
            unknown format; the message is one line naming the file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise CheckpointError(f"{path}: no such checkpoint file")
    if os.path.isdir(path):
        raise CheckpointError(f"{path}: is a directory, not a checkpoint file")
    try:
        with open(path, "rb") as file:
            head = file.read(4)
            if head == _ZIP_MAGIC:
                file.close()
                return _load_zip(path)
            if head[:1] == bytes([_PICKLE_PROTO]):
                file.seek(0)
                return _load_legacy(file, path)
        if not head:
            raise CheckpointError(f"{path}: empty file, not a PyTorch checkpoint")
        raise CheckpointError(f"{path}: unknown format (neither a zip archive nor a legacy PyTorch pickle)")
    except (UnsafePickleError, CheckpointError):
        raise
    except (OSError, zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, struct.error, UnicodeDecodeError,
            RuntimeError, NotImplementedError,  # zipfile: 'encrypted', unsupported flags or versions
            *_LZMA_ERRORS, *MALFORMED_PICKLE_ERRORS) as error:
        raise CheckpointError(
            f"{path}: truncated or corrupt PyTorch checkpoint ({type(error).__name__}: {_one_line(error)})"
        ) from None


# --------------------------------------------------------------------------------------------------
# Helpers for the converters
# --------------------------------------------------------------------------------------------------


def flatten_state_dict(d: Mapping[Any, Any] | Iterable[Any], prefix: str = "") -> dict[str, np.ndarray]:
    """Nested dicts / lists of arrays as one `{'a.b.0.c': array}` dict.

    Keys are joined with '.' (non-string keys and list indices via `str`); numpy scalars become 0-d
    arrays; other leaves (ints, strings, None, ...) are left out.
    """
    flat: dict[str, np.ndarray] = {}
    items = d.items() if isinstance(d, Mapping) else enumerate(d)
    for key, value in items:
        name = f"{prefix}{key}"
        if isinstance(value, np.ndarray):
            flat[name] = value
        elif isinstance(value, np.generic):
            flat[name] = np.asarray(value)
        elif isinstance(value, (Mapping, list, tuple)):
            flat.update(flatten_state_dict(value, prefix=name + "."))
    return flat


def strip_prefix(state_dict: Mapping[str, Any], prefix: str = "module.") -> dict[str, Any]:
    """`state_dict` with `prefix` (DataParallel's `module.`) removed from every key that has it, repeatedly.

    Raises:
      CheckpointError: a key appears both with and without the prefix.
    """
    out: dict[str, Any] = {}
    for key, value in state_dict.items():
        name = key
        while isinstance(name, str) and name.startswith(prefix):
            name = name[len(prefix):]
        if name in out:
            raise CheckpointError(f"checkpoint has key {name!r} both with and without a {prefix!r} prefix")
        out[name] = value
    return out


def _is_flat_state_dict(obj: Any) -> bool:
    return isinstance(obj, dict) and bool(obj) and all(
        isinstance(k, str) and isinstance(v, np.ndarray) for k, v in obj.items())


def state_dict_from_checkpoint(obj: Any, *keys: str) -> dict[str, Any]:
    """The weights of a loaded checkpoint.

    Args:
        obj: what `load_torch_checkpoint` returned.
        keys: where training checkpoints keep the weights, tried in order; default `('model', 'state_dict')`.

    Returns:
        The dict under the first of `keys` present (SPIN / FrankMocap body: `ckpt['model']`), else `obj`
        itself when it is a flat `name -> array` dict (FrankMocap hand: a plain state_dict).

    Raises:
        CheckpointError: neither.
    """
    keys = keys or ("model", "state_dict")
    if isinstance(obj, dict):
        for key in keys:
            if isinstance(obj.get(key), dict):
                return obj[key]
    if _is_flat_state_dict(obj):
        return obj
    found = f"a dict with keys {sorted(map(str, obj))[:8]}" if isinstance(obj, dict) else \
        f"a {type(obj).__name__}"
    raise CheckpointError(f"checkpoint holds no state dict under {list(keys)} and is not one itself ({found})")
