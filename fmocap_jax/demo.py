"""`fmocap demo`: the embedded body model posed in a few poses, exported as meshes and a picture.

This is the first stage of the project's demo; the full motion-capture demo builds on it.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from . import demo_poses
from .body_model import load_smplx, smplx_forward
from .mesh_export import write_glb, write_obj, write_png
from .render import render_views

_PANEL = (384, 384)


def run_demo(out_dir: str | Path = "demo_output", smplx_model: str | Path | None = None) -> list[Path]:
    """Pose the model in every `demo_poses.POSES` entry and write `.obj`, `.glb` and one PNG.

    Args:
      out_dir: folder for the outputs (created).
      smplx_model: an SMPL-X model file; None uses the embedded synthetic model.
    Returns:
      The files written, in order.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = load_smplx(smplx_model)
    faces = np.asarray(model.faces)
    forward = jax.jit(smplx_forward)
    written: list[Path] = []
    rows = []
    for name in demo_poses.POSES:
        vertices = np.asarray(forward(model, demo_poses.pose_params(model, name)).vertices)
        for suffix, write in ((".obj", write_obj), (".glb", write_glb)):
            path = out / f"{name}{suffix}"
            write(path, vertices, faces)
            written.append(path)
        rows.append(render_views(vertices, faces, views=((0, 0), (90, 0), (30, 20)), size=_PANEL))
    picture = out / "poses.png"
    write_png(picture, np.concatenate(rows, axis=0))
    written.append(picture)
    return written
