"""The `fmocap` command line: subcommands, outputs, and one-line errors with exit code 2."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fmocap_jax import load_smplx
from fmocap_jax.cli import main


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`fmocap ARGS` in a fresh interpreter, as a user would run it."""
    return subprocess.run([sys.executable, "-m", "fmocap_jax.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env={**os.environ, "PYTHONWARNINGS": "ignore"})


def test_help_lists_the_subcommands():
    entry_point = Path(sys.executable).with_name("fmocap")  # the console script pip installed
    result = subprocess.run([str(entry_point), "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    assert all(name in result.stdout for name in ("make-model", "demo", "convert-checkpoint"))


def test_demo_writes_meshes_and_a_picture(tmp_path, embedded_model_path):
    assert main(["demo", "--out", str(tmp_path / "out"), "--smplx-model", str(embedded_model_path)]) == 0
    out = tmp_path / "out"
    objs, glbs = sorted(out.glob("*.obj")), sorted(out.glob("*.glb"))
    assert len(objs) == len(glbs) >= 4
    model = load_smplx(embedded_model_path)
    mesh = trimesh.load(objs[0], process=False, maintain_order=True)
    assert mesh.vertices.shape == (model.num_vertices, 3)
    np.testing.assert_array_equal(mesh.faces, np.asarray(model.faces))
    import cv2

    picture = cv2.imread(str(out / "poses.png"))
    assert picture is not None and picture.shape[0] > 500
    assert (picture < 200).any(), "the picture shows the meshes, not only the background"


def test_make_model_writes_a_loadable_model(tmp_path, embedded_model_path):
    path = tmp_path / "model.npz"
    assert main(["make-model", "--out", str(path)]) == 0
    written, cached = np.load(path), np.load(embedded_model_path)
    for key in ("v_template", "f", "weights", "J_regressor", "shapedirs"):
        np.testing.assert_array_equal(written[key], cached[key])


@pytest.mark.parametrize("kind", ["missing", "corrupt", "hostile"])
def test_bad_model_file_is_one_line_and_exit_2(tmp_path, kind):
    path = tmp_path / ("model.pkl" if kind == "hostile" else "model.npz")
    marker = tmp_path / "marker"
    if kind == "corrupt":
        path.write_bytes(b"PK\x03\x04 this is not a zip archive")
    elif kind == "hostile":
        class Payload:
            def __reduce__(self):
                return (os.system, (f"touch {marker}",))

        path.write_bytes(pickle.dumps({"v_template": Payload()}, protocol=2))
    result = run_cli("demo", "--out", str(tmp_path / "out"), "--smplx-model", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path.name) in lines[0] and "Traceback" not in result.stderr
    assert not marker.exists()


def test_unwritable_output_is_one_line_and_exit_2(tmp_path, embedded_model_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = run_cli("demo", "--out", str(blocker / "sub"), "--smplx-model", str(embedded_model_path))
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


# --------------------------------------------------------------------------------------------------
# convert-checkpoint
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def released_files(tmp_path_factory):
    """Released-layout files of small random networks: the hand `.pth` (a plain state_dict) with its
    `mean_mano_params.pkl`, and the body `.pt` (`{'model': state_dict}`, with one stray key)."""
    import torch
    from torch_reference import HMR, HandNet, randomise

    from fmocap_jax.regressors import hand_mean_params

    torch.set_num_threads(2)
    folder = tmp_path_factory.mktemp("released")
    mean_file = folder / "mean_mano_params.pkl"
    with open(mean_file, "wb") as f:
        pickle.dump({"mean_pose": np.zeros(48)}, f)
    torch.manual_seed(0)
    hand = randomise(HandNet(torch.from_numpy(hand_mean_params(np.zeros(48)))), seed=1, linear_scale=0.01)
    torch.save(hand.state_dict(), folder / "pose_shape_best.pth")
    eye6 = torch.tensor([1.0, 0, 0, 1, 0, 0]).repeat(24)
    body = randomise(HMR(eye6, torch.zeros(10), torch.tensor([0.9, 0.0, 0.0])), seed=2, linear_scale=0.01)
    torch.save({"model": {**body.state_dict(), "smpl.stray": torch.zeros(2)}}, folder / "body.pt")
    return folder


def test_convert_checkpoint_hand(tmp_path, released_files, capsys):
    from fmocap_jax.regressors import hand_regressor, load_frankmocap_hand

    ckpt, mean = released_files / "pose_shape_best.pth", released_files / "mean_mano_params.pkl"
    out = tmp_path / "hand.npz"
    assert main(["convert-checkpoint", "hand", str(ckpt), "--mean-params", str(mean), "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    image = np.random.default_rng(0).standard_normal((1, 224, 224, 3)).astype(np.float32)
    ref = np.asarray(hand_regressor(load_frankmocap_hand(ckpt, mean), image))
    ours = np.asarray(hand_regressor(load_frankmocap_hand(out), image))
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-5 * np.abs(ref).max())


def test_convert_checkpoint_body(tmp_path, released_files, capsys):
    from fmocap_jax.regressors import body_regressor, load_frankmocap_body

    ckpt, out = released_files / "body.pt", tmp_path / "body.npz"
    assert main(["convert-checkpoint", "body", str(ckpt), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed and "smpl.stray" in printed
    converted = load_frankmocap_body(out)
    assert converted.unexpected_keys == ("smpl.stray",)
    image = np.random.default_rng(1).standard_normal((1, 224, 224, 3)).astype(np.float32)
    for ours, ref in zip(body_regressor(converted, image), body_regressor(load_frankmocap_body(ckpt), image),
                         strict=True):
        ref = np.asarray(ref)
        np.testing.assert_allclose(np.asarray(ours), ref, rtol=0, atol=1e-5 * np.abs(ref).max())


@pytest.mark.parametrize("case", ["missing", "corrupt", "hostile", "hostile-mean", "wrong-layout", "not-npz"])
def test_convert_checkpoint_bad_input_is_one_line_and_exit_2(tmp_path, released_files, capsys, case):
    marker = tmp_path / "marker"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    ckpt, mean = released_files / "pose_shape_best.pth", released_files / "mean_mano_params.pkl"
    out = tmp_path / "out.npz"
    if case == "missing":
        ckpt = tmp_path / "absent.pth"
    elif case == "corrupt":
        ckpt = tmp_path / "corrupt.pth"
        ckpt.write_bytes(b"PK\x03\x04 this is not a zip archive")
    elif case == "hostile":
        ckpt = tmp_path / "hostile.pth"
        ckpt.write_bytes(pickle.dumps({"main_encoder.conv1.weight": Payload()}, protocol=2))
    elif case == "hostile-mean":
        mean = tmp_path / "mean_mano_params.pkl"
        mean.write_bytes(pickle.dumps({"mean_pose": Payload()}, protocol=2))
    elif case == "wrong-layout":
        ckpt = released_files / "body.pt"  # a body checkpoint given as the hand's
    elif case == "not-npz":
        out = tmp_path / "out.pth"
    code = main(["convert-checkpoint", "hand", str(ckpt), "--mean-params", str(mean), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("fmocap: error:") and "Traceback" not in err
    assert not marker.exists() and not out.exists()
