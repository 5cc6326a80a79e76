"""Simulated regressors: module-like predictions of a clip whose truth is known.

FrankMocap's trained weights are licensed and not shipped, and untrained networks predict nothing
useful. To show and test the integration as the paper runs it (copy-and-paste of regressed body and
hands, then the optimisation), `SimulatedRegressors` stands in for the three modules on a
synthetic clip: it returns the true parameters with errors of known size, as
`integration.synthetic_clip` does: every body joint rotated by `joint_error_deg` about a random
axis, the wrists by `wrist_error_deg` (the body module's known weakness, paper section 3.3), the
global orientation by at most 5 degrees, the hands' global orientations by `hand_orient_error_deg`,
the fingers by `finger_error_deg`, the betas and the camera slightly. The errors are drawn from a
key folded with the frame index, so a frame's prediction does not depend on how frames were
chunked (a resumed run predicts the same).

It runs the same crop geometry as the networks (`preprocess.body_crop` gives the crop the camera
is expressed in; hand boxes as `NetworkRegressors` finds them), but no network. Single-person: each
detection of a frame is given the truth of the clip's one person.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..body import skeleton
from ..body.body_model import SmplxParams
from ..body.skeleton import HAND_ORDER
from ..geometry.camera import CropInfo, body_camera_for_crop
from ..body.hand_model import HandParams
from ..integration.wrist import wrist_global_rotmats
from ..regressors.preprocess import body_crop
from ..regressors.outputs import BodyPrediction, HandPrediction
from ..geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle, perturb_rotations
from .detection import Detection
from .modules import PersonPrediction, mean_hand_prediction
from .sources import Frame

__all__ = ["SimulatedRegressors"]


@jax.jit
def _simulate(key, truth: SmplxParams, camera, errors):
    """One frame's body and hand predictions (errors: degrees (joint, wrist, hand orient, finger))."""
    keys = jax.random.split(key, 9)
    body_pose = perturb_rotations(keys[0], truth.body_pose, errors[0])
    rows = np.array([skeleton.WRIST_JOINTS[s] - 1 for s in HAND_ORDER])
    body_pose = body_pose.at[rows].set(perturb_rotations(keys[1], truth.body_pose[rows], errors[1]))
    global_orient = perturb_rotations(keys[2], truth.global_orient[None], jnp.minimum(errors[0], 5.0))[0]
    rotmats = jax.vmap(axis_angle_to_matrix)(jnp.concatenate([global_orient[None], body_pose]))
    rotmats = jnp.concatenate([rotmats, jnp.broadcast_to(jnp.eye(3, dtype=rotmats.dtype), (2, 3, 3))])
    betas = truth.betas[:10] + 0.2 * jax.random.normal(keys[3], truth.betas[:10].shape, truth.betas.dtype)
    camera = camera + jax.random.normal(keys[4], (3,), camera.dtype) * jnp.asarray([0.02, 0.01, 0.01], camera.dtype)
    wrists = jax.vmap(matrix_to_axis_angle)(wrist_global_rotmats(truth))
    orients = perturb_rotations(keys[5], wrists, errors[2])
    fingers = jnp.stack([perturb_rotations(keys[6], truth.left_hand_pose, errors[3]),
                         perturb_rotations(keys[7], truth.right_hand_pose, errors[3])])
    return BodyPrediction(rotmats=rotmats, betas=betas, camera=camera), orients, fingers


@dataclasses.dataclass(frozen=True, eq=False)
class SimulatedRegressors:
    """Module-like predictions of a known single-person clip (see the module docstring).

    Attributes:
      truth: `SmplxParams` with a leading frame axis (hand poses: offsets from the mean hand).
      camera: (T, 3) the true body camera of `crop`.
      crop: the crop `camera` refers to.
      seed: the errors' seed.
    """

    truth: SmplxParams
    camera: np.ndarray
    crop: CropInfo
    seed: int = 0
    joint_error_deg: float = 15.0
    wrist_error_deg: float = 30.0
    hand_orient_error_deg: float = 5.0
    finger_error_deg: float = 10.0
    body_trained = True
    hand_trained = True
    body_source = "simulated"
    hand_source = "simulated"

    def predict(self, frames: Sequence[tuple[Frame, Sequence[Detection]]]) -> list[list[PersonPrediction | None]]:
        """As `NetworkRegressors.predict`: per frame, per detection, a `PersonPrediction` or None."""
        errors = jnp.asarray([self.joint_error_deg, self.wrist_error_deg, self.hand_orient_error_deg,
                              self.finger_error_deg], jnp.float32)
        truth_crop = CropInfo(*(jnp.asarray(a, jnp.float32) for a in self.crop))
        out = []
        for frame, detections in frames:
            people = []
            for d, det in enumerate(detections):
                cropped = body_crop(frame.image, det.body_box)
                if cropped is None:
                    people.append(None)
                    continue
                info = cropped[1]
                truth = jax.tree.map(lambda x: jnp.asarray(x[frame.index], jnp.float32), self.truth)
                key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(self.seed), frame.index), d)
                camera = body_camera_for_crop(jnp.asarray(self.camera[frame.index], jnp.float32), truth_crop,
                                              CropInfo(*(jnp.asarray(a, jnp.float32) for a in info)))
                body, orients, fingers = jax.tree.map(np.asarray, _simulate(key, truth, camera, errors))
                present = np.array([b is not None for b in det.hand_boxes])
                hands = [HandPrediction(camera=mean_hand_prediction().camera,
                                        params=HandParams(orients[h], fingers[h], np.asarray(body.betas)))
                         if present[h] else mean_hand_prediction() for h in range(2)]
                modules = ["body_simulated"] + [f"{side}_hand_simulated" for h, side in enumerate(HAND_ORDER) if present[h]]
                people.append(PersonPrediction(body, hands[0], hands[1], present, info, det.hand_boxes, tuple(modules)))
            out.append(people)
        return out
