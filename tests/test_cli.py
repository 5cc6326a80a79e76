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
    assert "make-model" in result.stdout and "demo" in result.stdout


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
