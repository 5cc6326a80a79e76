"""A synthetic, fully annotated hand dataset rendered from the body model's hand (no download).

`SyntheticHands` implements `training.samples.HandDataset`: sample `i` is a pure function of
`(seed, i)`, drawn from `np.random.default_rng([seed, i])` and rendered on demand. Each sample is
one hand of the SMPL-X model (the hand model H of `hand_model`: random finger pose, shape and
orientation), placed in front of a pinhole camera, lit, drawn over a random background, and cropped
"as the hand detector would give": the box around the 2D keypoints, squared and enlarged by
FrankMocap's 30% margin (`preprocess.HAND_MARGIN`, on all four sides: side = 1.6 x the long side of
the box), with a few percent of random jitter of centre and size, resized to `image_size` square.
The crop is rendered directly through its own intrinsics `K`: the same picture without resampling.

Frames and units (those of `training.samples`):

* **Camera frame**: x right, y down, z forward, metres; the camera sits at the origin with identity
  rotation. The hand model's output frame *is* this frame (FrankMocap's hand convention:
  `camera.project_hand_weak_perspective` projects its x, y directly), so `keypoints_3d` are
  `hand_forward(model, hand, HandParams(global_orient, hand_pose - mean, betas)).joints` plus a
  translation, and `global_orient` is the hand's `phi_h`.
* **Pixels**: `keypoints_2d = (K @ X)[:2] / Z` with the origin at the top-left *corner* of the
  top-left pixel (pixel (row, col) covers [col, col+1) x [row, row+1)), as `render.py` samples
  pixel centres at (col + 0.5, row + 0.5).
* **Poses**: `hand_pose` is the *absolute* (flat-hand) finger pose, `offset + model.<side>_hand_mean`;
  `hand_forward` takes the offset, `hand_pose - mean`. `HandScene.betas` (`SyntheticHands.scene`)
  has the shape, which `HandSample` does not carry.

How a sample is drawn (`draw_hand_scene`, then `render_hand_scene`); every step has its own child
stream of the sample's generator, so changing one range does not change what the others draw:

1. side: `sides[floor(u * len(sides))]`;
2. finger pose (`sample_finger_pose`): per joint, angles about anatomical axes of the model's rest
   hand (`finger_joint_frames`): flexion towards the palm, abduction, twist. A per-sample closure
   `g ~ U(0, 1)` shared by the fingers (coupling `closure_coupling`) sets each finger's curl, so
   fists, open hands and everything between occur; spread shrinks as a finger curls; the thumb has
   its own ranges (flexion across the palm towards the little finger, palmar abduction, twist);
   every angle gets a little noise;
3. betas `N(0, betas_std)` clipped to `+-betas_clip`;
4. global orientation: uniform on SO(3), or in a cone around "palm to the camera" (`palm_cone`),
   with a wrist bend for the forearm; both redrawn while the forearm points at the camera too
   steeply (`max_forearm_towards_camera_deg`);
5. placement: the keypoint centroid at depth `z` and image-plane offset `(X/Z, Y/Z)`;
6. crop jitter, skin tone, ambient and light direction, background, sensor noise.

A scene whose keypoints are mostly hidden (`max_occluded_fraction`, e.g. a hand behind its own
wrist) is drawn again from `default_rng([seed, i, attempt])`, attempt = 1, 2, ...

**Left hands** are drawn as the mirror image of the right-hand draw of the same `(seed, i)`: the
pose and orientation mirrored (`hand_model.mirror_axis_angles`), the placement, crop jitter and
light mirrored in x, the background and noise flipped, and then the *left* hand model posed with
those parameters and rendered. On a left-right symmetric model (the embedded one) a left sample is
therefore the horizontally flipped right sample of the same index (`tests/test_synthetic_hands.py`).

**Posing and rendering.** The body is posed so that the hand is exactly H's (`arm_pose_params`: the
wrist's global rotation is `phi_h`, fingers and shape as given) while the arm follows it rigidly,
bent at the wrist by a random `wrist_bend`; only the rendered vertices are skinned (`make_hand_rig`,
`pose_rig`: the hand model's vertices and, with `render_forearm`, the forearm's, ~1.5k of the
body's). On a model without pose correctives (the embedded one) the 21 keypoints equal
`hand_forward`'s up to float rounding (tested to 1e-6 m); with an official model's correctives the
five fingertip vertices may differ slightly (the correctives see the shoulder and wrist bend
instead of H's wrist rotation; not measured here, no official file). `render.rasterize` z-buffers
the front-facing triangles in screen space with depth `-1/Z` (affine in screen space under
perspective, so the z-buffer is exact); shading is ours, in the camera frame: Lambert plus ambient
with smooth, perspective-correctly interpolated vertex normals turned to the viewer. Optional
supersampling (`supersample`) averages `s x s` sub-pixels (anti-aliased edges).

**Visibility**: `"in_image"` (default, the `HandSample` convention: annotated and inside the image),
or `"unoccluded"`: also not hidden by another part of the hand or arm, judged on the z-buffer: the
surface in front of a keypoint must lie within `occlusion_radius_scale * r_j + occlusion_slack_m`
of it along the ray, `r_j` being the joint's distance to the nearest vertex of the rest hand (its own
flesh; the parent joint's for the five fingertips, which are surface vertices). Every sample's
flags are in `SyntheticHandRender.occluded` (`SyntheticHands.render`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from ....body.body_model import SmplxModel
from ....body.hand_model import HandModel, make_hand_model
from ....body.skeleton import HAND_ORDER
from ...samples import NUM_HAND_KEYPOINTS, HandSample
from ..readers import dataset_index

from .config import (BACKGROUND_KINDS, DATASET_NAME, ORIENTATION_MODES, SKIN_TONES_BGR, VISIBILITY_MODES,
                     SyntheticHandConfig)
from .rendering import SyntheticHandRender, crop_camera_matrix, project_points, render_hand, render_hand_scene
from .rig import (HandRig, RestHandAxes, arm_pose_params, finger_joint_frames, forearm_vertex_ids, make_hand_rig,
                  palm_to_camera_rotation, rest_hand_axes, rest_hand_joints, wrist_joint_frame)
from .scene import (HandScene, draw_hand_scene, mirror_hand_scene, random_background, sample_finger_pose,
                    sample_global_orient)

_MAX_SCENE_DRAWS = 20  # renders of a sample before keeping one with too many occluded keypoints

__all__ = [
    "BACKGROUND_KINDS",
    "DATASET_NAME",
    "ORIENTATION_MODES",
    "SKIN_TONES_BGR",
    "VISIBILITY_MODES",
    "HandRig",
    "HandScene",
    "RestHandAxes",
    "SyntheticHandArrays",
    "SyntheticHandConfig",
    "SyntheticHandRender",
    "SyntheticHands",
    "arm_pose_params",
    "crop_camera_matrix",
    "draw_hand_scene",
    "finger_joint_frames",
    "forearm_vertex_ids",
    "make_hand_rig",
    "mirror_hand_scene",
    "palm_to_camera_rotation",
    "project_points",
    "random_background",
    "render_hand",
    "render_hand_scene",
    "rest_hand_axes",
    "rest_hand_joints",
    "sample_finger_pose",
    "sample_global_orient",
    "wrist_joint_frame",
]


# ----------------------------------------------------------------------------------------------
# The dataset


class SyntheticHandArrays(NamedTuple):
    """Many samples stacked (numpy), N of them, S x S images; fields as in `HandSample`."""

    images: np.ndarray
    """(N, S, S, 3) uint8 BGR."""
    keypoints_2d: np.ndarray
    """(N, 21, 2) float32 pixels."""
    visible: np.ndarray
    """(N, 21) bool."""
    keypoints_3d: np.ndarray
    """(N, 21, 3) float32 camera frame, metres."""
    hand_pose: np.ndarray
    """(N, 15, 3) float32 absolute finger axis-angles."""
    global_orient: np.ndarray
    """(N, 3) float32."""
    camera_matrix: np.ndarray
    """(N, 3, 3) float32."""
    betas: np.ndarray
    """(N, num_betas) float32 shape coefficients the hands were posed with."""
    sides: np.ndarray
    """(N,) str "right" / "left"."""
    indices: np.ndarray
    """(N,) int64 sample indices."""


class SyntheticHands:
    """Synthetic hands rendered from a body model's hand: a `training.samples.HandDataset`.

    Args:
      model: the body model (`body_model.load_smplx`; the embedded model when no SMPL-X file).
      hand_models: `{side: HandModel}` (e.g. with FrankMocap's 778-vertex subsets); None builds
        `make_hand_model(model, side)` (the paper's nearest-joint rule) for each side of `sides`.
      num_samples: the dataset's length.
      seed: sample i is a pure function of `(seed, i)`.
      image_size: side of the square output crop, pixels.
      sides: the hands drawn from, uniformly ("right", "left" or both).
      config: the ranges (`SyntheticHandConfig`).
      cache_size: keep this many most recently generated samples (0: none).
    """

    name = DATASET_NAME

    def __init__(
        self,
        model: SmplxModel,
        hand_models: Mapping[str, HandModel] | None = None,
        *,
        num_samples: int,
        seed: int = 0,
        image_size: int = 128,
        sides: Sequence[str] = ("right",),
        config: SyntheticHandConfig = SyntheticHandConfig(),
        cache_size: int = 0,
    ):
        if int(num_samples) != num_samples or num_samples < 0:
            raise ValueError(f"num_samples must be a non-negative integer, got {num_samples!r}")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if int(image_size) != image_size or image_size < 8:
            raise ValueError(f"image_size must be an integer >= 8, got {image_size!r}")
        sides = tuple(sides)
        if not sides or any(side not in HAND_ORDER for side in sides):
            raise ValueError(f"sides must name some of {HAND_ORDER}, got {sides!r}")
        if not isinstance(config, SyntheticHandConfig):
            raise TypeError(f"config must be a SyntheticHandConfig, got {type(config).__name__}")
        if int(cache_size) != cache_size or cache_size < 0:
            raise ValueError(f"cache_size must be a non-negative integer, got {cache_size!r}")
        rigs = {}
        for side in dict.fromkeys(sides):
            hand = make_hand_model(model, side) if hand_models is None else hand_models.get(side)
            if hand is None:
                raise ValueError(f"hand_models has no {side!r} hand model (sides={sides})")
            if hand.side != side:
                raise ValueError(f"hand_models[{side!r}] is a {hand.side} hand model")
            rigs[side] = make_hand_rig(model, hand, config.render_forearm)
        self.model = model
        self.rigs = rigs
        self.hand_models = {side: rig.hand for side, rig in rigs.items()}
        self.num_samples = int(num_samples)
        self.seed = int(seed)
        self.image_size = int(image_size)
        self.sides = sides
        self.config = config
        self.cache_size = int(cache_size)
        self.rest_axes = rest_hand_axes(model)
        self._cache: OrderedDict[int, SyntheticHandRender] = OrderedDict()

    def __len__(self) -> int:
        return self.num_samples

    def _index(self, index) -> int:
        return dataset_index(index, self.num_samples, "synthetic hands")

    def sample_id(self, index: int) -> str:
        """The stable id of sample `index`: `"<seed>-<index>"` (the side is in the sample)."""
        return f"{self.seed}-{self._index(index):07d}"

    def scene(self, index: int) -> HandScene:
        """The drawn parameters of sample `index` (betas included, which `HandSample` lacks).

        Renders the sample (the accepted draw depends on the occlusion check), or takes it from the
        cache."""
        return self.render(index).scene

    def render(self, index: int) -> SyntheticHandRender:
        """Sample `index` with its scene, coverage, depth buffer and occlusion flags."""
        index = self._index(index)
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        for attempt in range(_MAX_SCENE_DRAWS):
            scene = draw_hand_scene(self.seed, index, self.sides, self.rest_axes, self.model.num_betas,
                                    self.image_size, self.config, attempt)
            result = render_hand_scene(self.model, self.rigs[scene.side], scene, self.image_size, self.config,
                                       self.sample_id(index))
            if result.occluded.mean() <= self.config.max_occluded_fraction:
                break
        if self.cache_size:
            self._cache[index] = result
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return result

    def __getitem__(self, index: int) -> HandSample:
        sample = self.render(index).sample
        if not self.cache_size:
            return sample
        return sample._replace(**{field: np.copy(value) for field, value in sample._asdict().items()
                                  if isinstance(value, np.ndarray)})

    def materialize(self, indices: Sequence[int] | None = None) -> SyntheticHandArrays:
        """Generate samples (all by default) and stack them; each equals `self[i]` exactly."""
        indices = range(self.num_samples) if indices is None else indices
        renders = [self.render(i) for i in indices]
        samples = [r.sample for r in renders]
        size = self.image_size

        def stack(values, shape, dtype):
            return np.stack(values) if values else np.zeros((0, *shape), dtype)

        return SyntheticHandArrays(
            images=stack([s.image for s in samples], (size, size, 3), np.uint8),
            keypoints_2d=stack([s.keypoints_2d for s in samples], (NUM_HAND_KEYPOINTS, 2), np.float32),
            visible=stack([s.visible for s in samples], (NUM_HAND_KEYPOINTS,), bool),
            keypoints_3d=stack([s.keypoints_3d for s in samples], (NUM_HAND_KEYPOINTS, 3), np.float32),
            hand_pose=stack([s.hand_pose for s in samples], (15, 3), np.float32),
            global_orient=stack([s.global_orient for s in samples], (3,), np.float32),
            camera_matrix=stack([s.camera_matrix for s in samples], (3, 3), np.float32),
            betas=stack([r.scene.betas for r in renders], (self.model.num_betas,), np.float32),
            sides=np.array([s.side for s in samples], dtype="<U5"),
            indices=np.array([self._index(i) for i in indices], dtype=np.int64),
        )
