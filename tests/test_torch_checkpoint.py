"""`fmocap_jax.files.torch_checkpoint`: torch.save files read without torch, hostile ones refused.

torch is imported here only to write reference checkpoints and to check the arrays we read back.
"""

from __future__ import annotations

import builtins
import io
import os
import pickle
import re
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from fmocap_jax.errors import CheckpointError, FmocapError, UnsafePickleError  # noqa: E402
from fmocap_jax.files.torch_checkpoint import (  # noqa: E402
    TORCH_GLOBALS,
    flatten_state_dict,
    load_torch_checkpoint,
    state_dict_from_checkpoint,
    strip_prefix,
)

FORMATS = pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])


class _Net(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 4, 3)
        self.bn = torch.nn.BatchNorm2d(4)
        self.fc = torch.nn.Linear(8, 5)


def _state_dict() -> dict:
    torch.manual_seed(0)
    net = _Net()
    net.bn.train()
    net.bn(torch.randn(2, 4, 5, 5))  # running stats and num_batches_tracked = 1
    sd = net.state_dict()
    shared = torch.arange(20, dtype=torch.float32)
    sd.update({
        "double": torch.randn(3, 2, dtype=torch.float64),
        "int": torch.tensor([[1, -2], [3, 2**40]], dtype=torch.int64),
        "int32": torch.tensor([7, -8], dtype=torch.int32),
        "int8": torch.tensor([-3, 4], dtype=torch.int8),
        "uint8": torch.tensor([250, 4], dtype=torch.uint8),
        "bool": torch.tensor([True, False, True]),
        "transposed": torch.randn(4, 3).t(),
        "permuted": torch.randn(2, 3, 4).permute(2, 0, 1),
        "strided": torch.randn(4, 6)[:, ::2],
        "offset_view": shared[7:13].view(2, 3),
        "shared_a": shared[:4],
        "shared_b": shared[10:],
        "scalar": torch.tensor(2.5),
        "empty": torch.zeros(0, 3),
        "half": torch.randn(5).half(),
        "bfloat16": torch.randn(2, 3).bfloat16(),
    })
    return sd


def _expected(t: torch.Tensor) -> np.ndarray:
    t = t.detach()
    return t.float().numpy() if t.dtype == torch.bfloat16 else t.numpy()


def _assert_arrays_equal(ours: dict, theirs: dict) -> None:
    assert set(ours) == set(theirs)
    for key, tensor in theirs.items():
        expected, got = _expected(tensor), ours[key]
        assert type(got) is np.ndarray, key
        assert got.dtype == expected.dtype and got.shape == expected.shape, key
        assert np.array_equal(got, expected), key


def _save(obj, path, zip_format: bool) -> str:
    torch.save(obj, path, _use_new_zipfile_serialization=zip_format)
    return str(path)


# --------------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------------


@FORMATS
def test_state_dict_round_trip(tmp_path, zip_format):
    sd = _state_dict()
    out = load_torch_checkpoint(_save(sd, tmp_path / "net.pth", zip_format))
    assert type(out) is dict and list(out) == list(sd)
    _assert_arrays_equal(out, sd)
    assert out["bn.num_batches_tracked"].dtype == np.int64 and out["bn.num_batches_tracked"] == 1
    assert out["bfloat16"].dtype == np.float32 and out["half"].dtype == np.float16
    # the memory order of transposed / permuted tensors is kept; arrays are independent and writable
    assert out["transposed"].strides == sd["transposed"].numpy().strides
    assert out["permuted"].strides == sd["permuted"].numpy().strides
    assert out["shared_a"].flags.writeable and not np.shares_memory(out["shared_a"], out["shared_b"])


@FORMATS
def test_spin_style_checkpoint_round_trip(tmp_path, zip_format):
    torch.manual_seed(1)
    net = _Net()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)
    net.fc(torch.randn(2, 8)).sum().backward()
    optimizer.step()
    weights = {f"module.{k}": v for k, v in net.state_dict().items()}
    ckpt = {"model": weights, "epoch": 3, "optimizer": optimizer.state_dict(),
            "meta": {"device": torch.device("cuda", 0), "loss": np.float32(0.25), "note": "best"}}
    out = load_torch_checkpoint(_save(ckpt, tmp_path / "spin.pt", zip_format))

    assert out["epoch"] == 3 and out["meta"]["device"] == "cuda:0" and out["meta"]["note"] == "best"
    assert out["meta"]["loss"] == np.float32(0.25) and out["meta"]["loss"].dtype == np.float32
    model = state_dict_from_checkpoint(out)
    assert model is out["model"]
    _assert_arrays_equal(model, weights)
    stripped = strip_prefix(model, "module.")
    assert set(stripped) == set(net.state_dict())
    _assert_arrays_equal(stripped, net.state_dict())

    opt = out["optimizer"]
    ref = optimizer.state_dict()
    assert opt["param_groups"] == ref["param_groups"]
    for index, state in ref["state"].items():
        _assert_arrays_equal(opt["state"][index], state)


@FORMATS
def test_parameters_and_plain_containers(tmp_path, zip_format):
    obj = {"param": torch.nn.Parameter(torch.ones(2, 2)), "items": [torch.arange(3), (1, "two", None)],
           "numpy": np.arange(4.0), "nested": {"x": 1.5, "flag": True}}
    out = load_torch_checkpoint(_save(obj, tmp_path / "misc.pt", zip_format))
    assert np.array_equal(out["param"], np.ones((2, 2), np.float32))
    assert np.array_equal(out["items"][0], np.arange(3))
    assert out["items"][1] == (1, "two", None)
    assert type(out["numpy"]) is np.ndarray and np.array_equal(out["numpy"], np.arange(4.0))
    assert out["nested"] == {"x": 1.5, "flag": True}


def test_zip_top_folder_name_may_vary(tmp_path):
    src = _save({"w": torch.arange(6.0).view(2, 3)}, tmp_path / "a.pt", True)
    renamed = tmp_path / "b.pt"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(renamed, "w") as zout:
        for info in zin.infolist():
            zout.writestr("weights_v2/" + info.filename.split("/", 1)[1], zin.read(info))
    assert np.array_equal(load_torch_checkpoint(renamed)["w"], np.arange(6.0, dtype=np.float32).reshape(2, 3))


def test_helpers():
    a, b = np.zeros(2), np.ones(3)
    nested = {"model": {"x.w": a}, "opt": {"state": {0: {"m": b}}, "groups": [{"lr": 0.1}]}, "epoch": 3,
              "s": np.float64(2.0)}
    flat = flatten_state_dict(nested)
    assert set(flat) == {"model.x.w", "opt.state.0.m", "s"} and flat["model.x.w"] is a
    assert flat["s"].shape == () and flatten_state_dict({"w": a}, prefix="net.") == {"net.w": a}

    assert strip_prefix({"module.a": a, "module.b": b}) == {"a": a, "b": b}
    assert strip_prefix({"module.a": a, "b": b}) == {"a": a, "b": b}  # key by key
    assert strip_prefix({"module.module.a": a}) == {"a": a}
    with pytest.raises(CheckpointError, match="both with and without"):
        strip_prefix({"module.a": a, "a": b})
    assert strip_prefix({}, "module.") == {}

    assert state_dict_from_checkpoint({"state_dict": {"w": a}, "epoch": 1}) == {"w": a}
    assert state_dict_from_checkpoint({"model": {"w": a}, "state_dict": {"v": b}}) == {"w": a}
    assert state_dict_from_checkpoint({"net": {"w": a}}, "net") == {"w": a}
    plain = {"w": a, "b": b}
    assert state_dict_from_checkpoint(plain) is plain
    for bad in ({"epoch": 3, "w": a}, [a], {}):
        with pytest.raises(CheckpointError):
            state_dict_from_checkpoint(bad)


def test_admitted_globals_are_only_tensor_rebuilding_and_containers():
    torch_names = {f"{m}.{n}" for m, n in TORCH_GLOBALS if not m.startswith(("numpy", "_codecs", "builtins",
                                                                              "__builtin__"))}
    assert torch_names == {
        "torch._utils._rebuild_tensor_v2", "torch._utils._rebuild_tensor", "torch._utils._rebuild_parameter",
        "collections.OrderedDict", "torch.device", "torch.UntypedStorage",
        *(f"torch.{t}Storage" for t in ("Float", "Double", "Half", "BFloat16", "Long", "Int", "Short",
                                        "Char", "Byte", "Bool", "ComplexFloat", "ComplexDouble")),
    }
    assert ("builtins", "eval") not in TORCH_GLOBALS and ("builtins", "getattr") not in TORCH_GLOBALS


# --------------------------------------------------------------------------------------------------
# Hostile checkpoints
# --------------------------------------------------------------------------------------------------


class _Call:
    """Pickles as `fn(*args)`."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def _write_marker_code(marker) -> str:
    return f"open({str(marker)!r}, 'w').close()"


def _payloads(tmp_path, marker):
    """name -> (payload object, the function's name; protocol 2 may write another module name)."""
    inner = tmp_path / "inner.pkl"
    inner.write_bytes(pickle.dumps(_Call(eval, _write_marker_code(marker)), protocol=2))
    return {
        "os.system": (_Call(os.system, f"touch {marker}"), "system"),
        "builtins.eval": (_Call(eval, _write_marker_code(marker)), "eval"),
        "subprocess.Popen": (_Call(subprocess.Popen, [sys.executable, "-c", _write_marker_code(marker)]),
                             "Popen"),
        # torch.load(inner, None, pickle): an explicit pickle_module turns weights_only off
        "torch.load": (_Call(torch.load, str(inner), None, _Call(builtins.__import__, "pickle")),
                       "load"),
    }


def _prove_live(data: bytes, marker) -> None:
    """Plain pickle really runs the payload (so refusing it is what keeps the marker away)."""
    try:
        result = pickle.loads(data)
    except RuntimeError:  # torch.load of the inner file runs its payload, then finds no torch magic number
        result = None
    if isinstance(result, dict) and isinstance(result.get("conv.weight"), subprocess.Popen):
        result["conv.weight"].wait()
    assert marker.exists(), "payload is not live"
    marker.unlink()


def _hostile_zip(path, evil_pickle: bytes) -> None:
    """A genuine torch.save zip whose data.pkl is replaced."""
    genuine = io.BytesIO()
    torch.save({"fc.weight": torch.ones(2)}, genuine)
    with zipfile.ZipFile(genuine) as zin, zipfile.ZipFile(path, "w") as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, evil_pickle if info.filename.endswith("/data.pkl") else zin.read(info))


def _legacy_header() -> bytes:
    sys_info = {"protocol_version": 1001, "little_endian": True, "type_sizes": {"short": 2, "int": 4, "long": 4}}
    return b"".join(pickle.dumps(x, protocol=2) for x in (0x1950A86A20F9469CFC6C, 1001, sys_info))


@pytest.mark.parametrize("payload", ["os.system", "builtins.eval", "subprocess.Popen", "torch.load"])
@FORMATS
def test_hostile_checkpoint_refused_before_it_runs(tmp_path, payload, zip_format):
    marker = tmp_path / "pwned"
    evil, global_name = _payloads(tmp_path, marker)[payload]
    data = pickle.dumps({"conv.weight": evil}, protocol=2)
    _prove_live(data, marker)

    path = tmp_path / "evil.pth"
    if zip_format:
        _hostile_zip(path, data)
    else:
        path.write_bytes(_legacy_header() + data + pickle.dumps([], protocol=2))
    with pytest.raises(UnsafePickleError, match=rf"global '[\w.]+\.{global_name}'") as info:
        load_torch_checkpoint(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert not marker.exists()


def test_hostile_legacy_header_refused(tmp_path):
    marker = tmp_path / "pwned"
    evil = pickle.dumps(_Call(eval, _write_marker_code(marker)), protocol=2)
    path = tmp_path / "evil.pt"
    path.write_bytes(evil + _legacy_header())
    with pytest.raises(UnsafePickleError, match=r"'__builtin__\.eval'"):
        load_torch_checkpoint(path)
    assert not marker.exists()


@FORMATS
def test_pickled_module_refused(tmp_path, zip_format):
    with pytest.raises(UnsafePickleError, match="torch.nn.modules"):
        load_torch_checkpoint(_save(torch.nn.Linear(2, 2), tmp_path / "whole_model.pt", zip_format))


def test_calling_a_storage_type_is_not_code(tmp_path):
    # torch.FloatStorage is admitted only as a dtype marker: calling it is a corrupt file, not a call
    data = b"\x80\x02ctorch\nFloatStorage\n)R."
    path = tmp_path / "call.pth"
    _hostile_zip(path, data)
    with pytest.raises(CheckpointError):
        load_torch_checkpoint(path)


# --------------------------------------------------------------------------------------------------
# Bad files
# --------------------------------------------------------------------------------------------------


def _assert_one_line_error(path) -> CheckpointError:
    with pytest.raises(CheckpointError) as info:
        load_torch_checkpoint(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    assert isinstance(info.value, FmocapError)
    return info.value


def test_missing_directory_empty_unknown(tmp_path):
    assert "no such" in str(_assert_one_line_error(tmp_path / "absent.pth"))
    assert "directory" in str(_assert_one_line_error(tmp_path))
    (tmp_path / "empty.pth").write_bytes(b"")
    _assert_one_line_error(tmp_path / "empty.pth")
    (tmp_path / "text.pth").write_text("hello, this is not a checkpoint\n")
    assert "unknown format" in str(_assert_one_line_error(tmp_path / "text.pth"))
    (tmp_path / "plain.pkl").write_bytes(pickle.dumps({"a": 1}, protocol=2))
    assert "magic" in str(_assert_one_line_error(tmp_path / "plain.pkl"))
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("readme.txt", "hi")
    assert "data.pkl" in str(_assert_one_line_error(tmp_path / "other.zip"))


@FORMATS
def test_every_truncation_is_a_checkpoint_error(tmp_path, zip_format):
    data = open(_save({"w": torch.arange(6.0), "n": torch.tensor(3)}, tmp_path / "ok.pt", zip_format), "rb").read()
    cut = tmp_path / "cut.pt"
    step = max(1, len(data) // 400)
    for size in range(1, len(data), step):
        cut.write_bytes(data[:size])
        _assert_one_line_error(cut)


def test_zip_storage_of_wrong_size_or_missing(tmp_path):
    src = _save({"w": torch.arange(6.0)}, tmp_path / "ok.pt", True)
    with zipfile.ZipFile(src) as zin:
        entries = {info.filename: zin.read(info) for info in zin.infolist()}
    storage = next(n for n in entries if n.endswith("/data/0"))
    for name, content in (("short.pt", entries[storage][:-4]), ("missing.pt", None)):
        with zipfile.ZipFile(tmp_path / name, "w") as zout:
            for entry, raw in entries.items():
                if entry != storage or content is not None:
                    zout.writestr(entry, content if entry == storage else raw)
        assert "storage" in str(_assert_one_line_error(tmp_path / name))


def test_legacy_storage_count_mismatch(tmp_path):
    data = bytearray(open(_save({"w": torch.arange(6.0)}, tmp_path / "ok.pt", False), "rb").read())
    count_at = len(data) - 6 * 4 - 8
    assert int.from_bytes(data[count_at:count_at + 8], "little") == 6
    data[count_at:count_at + 8] = (7).to_bytes(8, "little")
    (tmp_path / "bad.pt").write_bytes(bytes(data))
    _assert_one_line_error(tmp_path / "bad.pt")
    data[count_at:count_at + 8] = (2**62).to_bytes(8, "little")  # a huge claim must not be allocated
    (tmp_path / "bad.pt").write_bytes(bytes(data))
    _assert_one_line_error(tmp_path / "bad.pt")


def test_out_of_bounds_tensor_view_refused(tmp_path):
    # a tensor that claims more elements than its storage holds: refused, never read past the buffer
    evil = (b"\x80\x02}X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n"
            b"((X\x07\x00\x00\x00storagectorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x02tQ"
            b"K\x00K\x04\x85K\x01\x85\x89)tRs.")
    path = tmp_path / "oob.pth"
    _hostile_zip(path, evil)
    assert "storage" in str(_assert_one_line_error(path))


_GOOD = {}


@FORMATS
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(min_value=0), st.integers(1, 255)), min_size=1, max_size=4))
def test_corrupted_bytes_never_leak_other_errors(tmp_path, zip_format, flips):
    if zip_format not in _GOOD:
        _GOOD[zip_format] = open(_save({"w": torch.arange(6.0), "b": torch.ones(2, 2).t()},
                                       tmp_path / f"good{zip_format}.pt", zip_format), "rb").read()
    data = bytearray(_GOOD[zip_format])
    for position, xor in flips:
        data[position % len(data)] ^= xor
    path = tmp_path / "flipped.pt"
    path.write_bytes(bytes(data))
    try:
        load_torch_checkpoint(path)
    except (CheckpointError, UnsafePickleError) as error:
        assert "\n" not in str(error)


def test_loader_never_imports_torch(tmp_path):
    path = _save({"w": torch.arange(3.0)}, tmp_path / "w.pt", True)
    code = ("import sys; from fmocap_jax.files.torch_checkpoint import load_torch_checkpoint as L; "
            f"assert L({path!r})['w'].tolist() == [0.0, 1.0, 2.0]; assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=os.path.dirname(os.path.dirname(__file__)))
