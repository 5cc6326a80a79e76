"""The landmark modules of the regression stage (`pipeline/modules.py` with `landmarks=True`).

MediaPipe's world landmarks stand in for the body and hand networks: every body of a chunk is one
batched call, every hand of a chunk one more (both sides in one batch), each padded to
`batch_bucket`; the results equal the per-person (per-hand) functions of `regressors.mediapipe`.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.body.body_model import load_smplx
from fmocap_jax.integration.keypoints import OPENPOSE_BODY25_HANDS
from fmocap_jax.pipeline import modules
from fmocap_jax.pipeline.detection import Detection, WorldLandmarks
from fmocap_jax.pipeline.sources import Frame
from fmocap_jax.regressors import mediapipe as mp

HAND_TOLERANCE = 2e-6
"""float32: a vmapped program rounds a few ulp differently from the one-hand program (radians)."""


pytestmark = pytest.mark.usefixtures("float32")  # the module in float32, as the pipeline runs it


@pytest.fixture(scope="module")
def model(embedded_model_path, float32):
    return load_smplx(embedded_model_path)


def _person(rng, x0: float, hand_boxes=(True, True), hand_landmarks=(True, True), nan_left=False,
            with_landmarks=True) -> Detection:
    k = OPENPOSE_BODY25_HANDS.num_keypoints
    keypoints = np.concatenate([rng.uniform([x0, 50], [x0 + 150, 400], (k, 2)), rng.uniform(0.2, 1.0, (k, 1))], 1)
    pose = np.concatenate([rng.normal(0.0, 0.3, (33, 3)), rng.uniform(0.3, 1.0, (33, 1))], 1)
    hands = [rng.normal(0.0, 0.05, (21, 3)) if given else None for given in hand_landmarks]
    if nan_left:
        hands[0] = np.full((21, 3), np.nan)
    boxes = tuple(np.array([x0 + 10.0 * h, 200.0, 40.0, 40.0]) if given else None for h, given in enumerate(hand_boxes))
    return Detection(keypoints, OPENPOSE_BODY25_HANDS, np.array([x0, 40.0, 160.0, 380.0]), boxes,
                     WorldLandmarks(pose, hands[0], hands[1]) if with_landmarks else None)


def _counted(monkeypatch, name):
    """Replace `modules.<name>` by a wrapper recording each call's first array argument's shape."""
    calls, original = [], getattr(modules, name)

    def wrapper(model, batch, *args):
        calls.append(batch.shape)
        return original(model, batch, *args)

    monkeypatch.setattr(modules, name, wrapper)
    return calls


def test_hands_of_both_sides_batch_into_one_program_equal_to_per_hand(model):
    rng = np.random.default_rng(1)
    hands = jnp.asarray(rng.normal(0.0, 0.05, (6, 21, 3)), jnp.float32)
    right = np.array([False, True, True, False, True, False])
    batched = mp.hand_predictions_from_world_landmarks(model, hands, jnp.asarray(right))
    for n in range(6):
        one = mp.hand_prediction_from_world_landmarks(model, hands[n], "right" if right[n] else "left")
        for got, want in zip(jax.tree.leaves(jax.tree.map(lambda a: a[n], batched)), jax.tree.leaves(one)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=HAND_TOLERANCE)
    # The side is traced: another mix of sides reuses the compiled program.
    programs = mp.hand_predictions_from_world_landmarks._cache_size()
    mp.hand_predictions_from_world_landmarks(model, hands, jnp.asarray(~right))
    assert mp.hand_predictions_from_world_landmarks._cache_size() == programs
    with pytest.raises(ValueError, match=r"\(N, 21, 3\)"):
        mp.hand_predictions_from_world_landmarks(model, hands[0], jnp.asarray(right[:1]))


def test_a_chunk_is_one_body_call_and_one_hand_call(model, monkeypatch):
    rng = np.random.default_rng(0)
    image = np.zeros((480, 640, 3), np.uint8)
    people = [[_person(rng, 20.0)],
              [_person(rng, 20.0, hand_boxes=(False, True)), _person(rng, 300.0, hand_landmarks=(True, False)),
               _person(rng, 450.0, nan_left=True, with_landmarks=False)]]
    chunk = [(Frame(f, f"f{f}", image), dets) for f, dets in enumerate(people)]
    body_calls = _counted(monkeypatch, "_landmark_bodies")
    hand_calls = _counted(monkeypatch, "hand_predictions_from_world_landmarks")
    out = modules.NetworkRegressors(model, landmarks=True).predict(chunk)

    assert body_calls == [(4, 33, 4)]  # 3 posed bodies in a bucket of 4 (the fourth has no landmarks)
    assert hand_calls == [(4, 21, 3)]  # 4 hands with landmarks: left + right, right, left
    labels = [[p.modules for p in frame] for frame in out]
    assert labels == [[("body_mediapipe_landmarks", "left_hand_mediapipe_landmarks", "right_hand_mediapipe_landmarks")],
                      [("body_mediapipe_landmarks", "right_hand_mediapipe_landmarks"),
                       ("body_mediapipe_landmarks", "left_hand_mediapipe_landmarks", "right_hand_mean"),
                       ("body_mean_pose", "left_hand_mean", "right_hand_mean")]]
    mean = modules.mean_hand_prediction()
    for frame, dets in zip(out, people):
        for prediction, det in zip(frame, dets):
            for h, (side, hand) in enumerate(zip(("left", "right"), (prediction.left_hand, prediction.right_hand))):
                world = None if det.world_landmarks is None else getattr(det.world_landmarks, f"{side}_hand")
                if world is not None and np.isfinite(world).all() and det.hand_boxes[h] is not None:
                    want = mp.hand_prediction_from_world_landmarks(model, jnp.asarray(world, jnp.float32), side)
                else:
                    want = mean
                for got, expected in zip(jax.tree.leaves(hand), jax.tree.leaves(want)):
                    np.testing.assert_allclose(got, np.asarray(expected), rtol=0, atol=HAND_TOLERANCE)
            assert list(prediction.hands_present) == [b is not None for b in det.hand_boxes]
    # the landmark bodies' shape: the betas of their world landmarks' lengths; the mean pose's: zeros
    from fmocap_jax.integration.landmark_shape import betas_from_world_landmarks

    for frame, dets in zip(out, people):
        for prediction, det in zip(frame, dets):
            want = (np.zeros(10) if det.world_landmarks is None
                    else betas_from_world_landmarks(model, det.world_landmarks.pose))
            np.testing.assert_allclose(prediction.body.betas, want, atol=1e-6)
