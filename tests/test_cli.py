"""The `fmocap` command line: subcommands, outputs, and one-line errors with exit code 2.

The commands run in-process (`cli.main(argv)`, stdout and stderr captured); one test runs the
installed `fmocap` console script in a fresh process.
"""

from __future__ import annotations

import json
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


def test_help_lists_the_subcommands():
    entry_point = Path(sys.executable).with_name("fmocap")  # the console script pip installed
    result = subprocess.run([str(entry_point), "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    assert all(name in result.stdout for name in ("make-model", "demo", "run", "convert-checkpoint"))


def test_demo_end_to_end_accuracy_and_outputs(tmp_path, embedded_model_path, capsys):
    """`fmocap demo` on a short clip: every run's outputs exist and the accuracy is within bounds.

    Bounds (measured 16 frames: untrained body ~80 mm / 2D ~8 px; copy-paste 2D ~30 px; optimise body
    ~50 mm, hands ~10 mm, 2D ~1.6 px) with room for noise; the optimisation must beat copy-and-paste.
    """
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--frames", "16", "--smplx-model", str(embedded_model_path),
                 "--no-real-photo"])
    printed = capsys.readouterr()
    assert code == 0, printed.err[-2000:]
    assert "body mm" in printed.out and "optimize_untrained" in printed.out
    rows = {row["name"]: row for row in json.loads((out / "accuracy.json").read_text())}
    assert set(rows) == {"optimize_untrained", "copy_paste", "optimize"}
    fit, paste, untrained = rows["optimize"], rows["copy_paste"], rows["optimize_untrained"]
    assert fit["body_mpjpe_mm"] < 70 and fit["hand_mpjpe_mm"] < 15 and fit["keypoints_px"] < 3
    assert fit["keypoints_px"] < 0.3 * paste["keypoints_px"] and fit["body_mpjpe_mm"] < paste["body_mpjpe_mm"]
    assert paste["keypoints_px"] > 10  # the simulated modules' errors are really there
    assert untrained["body_mpjpe_mm"] < 120 and untrained["keypoints_px"] < 15
    assert all(row["frames_per_second"] > 0 for row in rows.values())
    import cv2

    for name in rows:
        run = out / name
        video = cv2.VideoCapture(str(run / "render.mp4"))
        assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 16
        assert int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 2 * 640  # the frame and the side view
        assert (run / "tracks" / "track_000.npz").is_file() and (run / "tracks" / "track_000.bvh").is_file()
        assert len(list((run / "meshes").glob("*.obj"))) == len(list((run / "meshes").glob("*.glb"))) == 3
    model = load_smplx(embedded_model_path)
    mesh = trimesh.load(next((out / "optimize" / "meshes").glob("*.obj")), process=False, maintain_order=True)
    assert mesh.vertices.shape == (model.num_vertices, 3)
    np.testing.assert_array_equal(mesh.faces, np.asarray(model.faces))


def test_make_model_writes_a_loadable_model(tmp_path, embedded_model_path):
    path = tmp_path / "model.npz"
    assert main(["make-model", "--out", str(path)]) == 0
    written, cached = np.load(path), np.load(embedded_model_path)
    for key in ("v_template", "f", "weights", "J_regressor", "shapedirs"):
        np.testing.assert_array_equal(written[key], cached[key])


@pytest.mark.parametrize("kind", ["missing", "corrupt", "hostile"])
def test_bad_model_file_is_one_line_and_exit_2(tmp_path, capsys, kind):
    path = tmp_path / ("model.pkl" if kind == "hostile" else "model.npz")
    marker = tmp_path / "marker"
    if kind == "corrupt":
        path.write_bytes(b"PK\x03\x04 this is not a zip archive")
    elif kind == "hostile":
        class Payload:
            def __reduce__(self):
                return (os.system, (f"touch {marker}",))

        path.write_bytes(pickle.dumps({"v_template": Payload()}, protocol=2))
    code = main(["demo", "--out", str(tmp_path / "out"), "--smplx-model", str(path)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(path.name) in lines[0] and "Traceback" not in err
    assert not marker.exists()


def test_unwritable_output_is_one_line_and_exit_2(tmp_path, capsys, embedded_model_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(["demo", "--out", str(blocker / "sub"), "--smplx-model", str(embedded_model_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


# --------------------------------------------------------------------------------------------------
# convert-checkpoint
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def released_files(tmp_path_factory):
    """Released-layout files of small random networks: the hand `.pth` (a plain state_dict) with its
    `mean_mano_params.pkl`, and the body `.pt` (`{'model': state_dict}`, with one stray key)."""
    import torch
    from torch_reference import HMR, HandNet, randomise

    from fmocap_jax.regressors.frankmocap import hand_mean_params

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
    from fmocap_jax.regressors.frankmocap import hand_regressor, load_frankmocap_hand

    ckpt, mean = released_files / "pose_shape_best.pth", released_files / "mean_mano_params.pkl"
    out = tmp_path / "hand.npz"
    assert main(["convert-checkpoint", "hand", str(ckpt), "--mean-params", str(mean), "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    image = np.random.default_rng(0).standard_normal((1, 224, 224, 3)).astype(np.float32)
    ref = np.asarray(hand_regressor(load_frankmocap_hand(ckpt, mean), image))
    ours = np.asarray(hand_regressor(load_frankmocap_hand(out), image))
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-5 * np.abs(ref).max())


def test_convert_checkpoint_body(tmp_path, released_files, capsys):
    from fmocap_jax.regressors.frankmocap import body_regressor, load_frankmocap_body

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


@pytest.mark.parametrize("case", ["hand-both-missing", "hand-junk-no-mean", "hand-mean-missing",
                                  "body-both-missing", "body-mean-missing"])
def test_checkpoint_is_checked_before_its_mean_file(tmp_path, released_files, capsys, case):
    """The error names the first wrong file in the order checkpoint (exists, reads), then mean file."""
    kind, ckpt, mean = case.split("-")[0], released_files / "pose_shape_best.pth", None
    if case == "hand-both-missing":
        ckpt, mean = tmp_path / "missing.pth", tmp_path / "missing.pkl"
        named = ckpt
    elif case == "hand-junk-no-mean":
        ckpt = named = tmp_path / "junk.pth"
        ckpt.write_bytes(b"\x13" + np.random.default_rng(0).bytes(4095))  # neither a zip nor a pickle
    elif case == "hand-mean-missing":
        mean = named = tmp_path / "missing.pkl"
    elif case == "body-both-missing":
        ckpt, mean = tmp_path / "missing.pt", tmp_path / "missing.npz"
        named = ckpt
    else:
        ckpt, mean = released_files / "body.pt", tmp_path / "missing.npz"
        named = mean
    argv = ["convert-checkpoint", kind, str(ckpt), "--out", str(tmp_path / "out.npz")]
    if mean is not None:
        argv += ["--mean-params", str(mean)]
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "Traceback" not in err[0], err
    assert str(named) in err[0], err[0]
    others = {str(p) for p in (ckpt, mean) if p is not None} - {str(named)}
    assert not any(other in err[0] for other in others), err[0]
    if case == "hand-junk-no-mean":
        assert "mean_mano_params" not in err[0] and "unknown format" in err[0]
