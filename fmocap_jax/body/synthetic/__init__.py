"""A procedurally generated body model in the SMPL-X `.npz` layout (the embedded synthetic model).

The licensed SMPL-X files are not available, so the project ships its own humanoid, written in the official
file layout so that both our loader and the reference `smplx` package load it unchanged. Construction:

1. Design (`design.make_design`): the 55 joint positions of a 1.70 m neutral adult in the SMPL-X T-pose
   (metres, y up, facing +z, the body's left at +x, pelvis joint at the origin), from nominal bone offsets
   scaled by a few seeded proportion factors; the right side mirrors the left. The body is a tree of
   implicit primitives (tapered capsules, ellipsoids, rounded boxes) laid along the bones, whose nodes
   combine their children by an exponential smooth-min ("lse") or a hard min (between the fingers and
   between the legs, so that they stay apart).
2. Surface (`meshing.build_mesh`): the field is sampled on a rectilinear grid (2.5-3 mm around the hands,
   3.5 mm on the head, 4-5 mm elsewhere), evaluated in full only in blocks near the surface; `skimage`
   marching cubes extracts the zero level set and `fast_simplification` decimates it. A small isotropic
   remesher (edge split / collapse / flip toward a per-part edge length, tangential relaxation, projection
   back onto the implicit surface) then gives even triangles at about 11k vertices, dense on the fingers and
   face. Finally the x >= 0 half is cut at the midplane and joined to its mirror image, so the mesh is
   exactly left-right symmetric (vertex i has a mirror vertex), closed, manifold, genus 0, outward-wound.
3. Keypoints: the vertex of each of the 21 SMPL-X vertex joints (nose tip, eye fronts, ears, toes, heels,
   fingertips) is chosen geometrically and the vertex order is permuted so that it sits at its official id.
4. Rigging: `J_regressor` rows are convex combinations of the surface points hit by rays cast from each
   joint, so they reproduce the designed joints exactly. Skinning weights start from a part labelling (the
   nearest bone among those allowed for the nearest primitive) and are blended across every seam by
   area-weighted kernel averages over a joint-specific width; at most 4 non-zero weights per vertex.
5. Blend shapes: 10 shape and 10 expression directions, each a smooth displacement field of the rest
   mesh; pose correctives are zero. Hand pose space: synergy rows completed to an orthonormal basis.
6. Face landmarks: the 51 static iBUG landmarks by frontal ray casting; placeholders for the 79 x 17
   dynamic contour landmarks.

Every per-vertex array is made exactly mirror-symmetric, so joints and their shape derivatives mirror
too (FrankMocap's left-hand un-flip relies on that). Everything is deterministic in `seed`.

Where things are: `implicit` (the signed-distance primitives, their smooth-union tree, block-wise field
evaluation, projection onto the surface), `design` (proportions, joints, the hand layout, the body's
primitive tree; `designed_joints`), `meshing` (grid sampling, marching cubes, decimation, the remesher,
relaxation, mirror-symmetrising, manifold checks), `rigging` (keypoint vertices and the vertex order, the
joint regressor, part labels, skinning weights), `blendshapes` (shape and expression directions, face
landmarks, the hand pose space), `_common` (joint lookup, mirroring, mesh geometry helpers); this module
assembles the arrays and writes the file.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

from fmocap_jax.body.skeleton import NUM_JOINTS, NUM_POSE_BASIS, PARENTS
from fmocap_jax.files.atomic_files import atomic_write
from fmocap_jax.files.cache_folder import cache_root

from ._common import mirror_points
from .blendshapes import expression_directions, hand_pose_space, landmarks, mirror_hand_pose, shape_directions
from .design import designed_joints, make_design
from .meshing import build_mesh
from .rigging import joint_regressor, keypoint_vertices, order_vertices, part_labels, skinning_weights

__all__ = ["GENERATOR_VERSION", "default_model_path", "designed_joints", "write_synthetic_smplx"]

GENERATOR_VERSION = "2"
"""Bumped whenever the generator's output changes, so that cached model files are rebuilt."""

NUM_SHAPE_SPACE = 300  # shapedirs[:, :, :300] are shape, [:, :, 300:400] expression
NUM_EXPRESSION_SPACE = 100


def _build_arrays(seed: int) -> dict:
    """Every array of the model file, keyed and shaped as in the official SMPL-X .npz."""
    design = make_design(seed)
    v, f, mirror = build_mesh(design)
    v, f, mirror = order_vertices(v, f, mirror, keypoint_vertices(v, design, mirror))
    weights = skinning_weights(v, f, mirror, part_labels(v, f, design))
    shapedirs = np.zeros((len(v), 3, NUM_SHAPE_SPACE + NUM_EXPRESSION_SPACE))
    shapedirs[:, :, :10] = shape_directions(v, f, weights, design)
    shapedirs[:, :, NUM_SHAPE_SPACE:NUM_SHAPE_SPACE + 10] = expression_directions(v, f, weights, design)
    shapedirs = (shapedirs + mirror_points(shapedirs[mirror], axis=1)) / 2
    components, mean = hand_pose_space(design)
    lmk_faces, lmk_bary, dyn_faces, dyn_bary = landmarks(v, f, design)
    f32 = np.float32
    return {
        "v_template": v.astype(f32),
        "f": f.astype(np.int32),
        "kintree_table": np.stack([np.array(PARENTS), np.arange(NUM_JOINTS)]).astype(np.int64),
        "J_regressor": joint_regressor(v, f, mirror, design).astype(f32),
        "weights": weights.astype(f32),
        "shapedirs": shapedirs.astype(f32),
        "posedirs": np.zeros((len(v), 3, NUM_POSE_BASIS), f32),
        "hands_componentsr": components.astype(f32),
        "hands_componentsl": mirror_hand_pose(components).astype(f32),
        "hands_meanr": mean.astype(f32),
        "hands_meanl": mirror_hand_pose(mean).astype(f32),
        "lmk_faces_idx": lmk_faces.astype(np.int64),
        "lmk_bary_coords": lmk_bary.astype(f32),
        "dynamic_lmk_faces_idx": dyn_faces.astype(np.int64),
        "dynamic_lmk_bary_coords": dyn_bary.astype(f32),
    }


def write_synthetic_smplx(path, seed: int = 0) -> pathlib.Path:
    """Generate the synthetic model for `seed` and write it to `path` as an SMPL-X-layout .npz.

    Written atomically (`files.atomic_files.atomic_write`: readers never see a partial file). Same seed,
    same arrays. Returns the path.

    Raises:
      OutputWriteError: the file cannot be written (one line naming it)."""
    path = pathlib.Path(path)
    arrays = _build_arrays(seed)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:  # a file object: np.savez_compressed would add ".npz" to a name
            np.savez_compressed(fh, **arrays)

    atomic_write(path, write)
    return path


def default_model_path() -> pathlib.Path:
    """The embedded synthetic model (seed 0), generated on first use under $FMOCAP_CACHE (else
    ~/.cache/fmocap_jax/); the file name carries GENERATOR_VERSION. Safe when processes race: each
    writes its own temporary file and atomically replaces the target."""
    path = cache_root() / f"smplx_synthetic_v{GENERATOR_VERSION}.npz"
    if not path.exists():
        print(f"fmocap_jax: building the embedded synthetic SMPL-X model in {path}", file=sys.stderr)
        write_synthetic_smplx(path, seed=0)
    return path
