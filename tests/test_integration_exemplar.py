"""The exemplar fine-tuning prior: Adam on the body network's weights reduces the frame's 2D loss.

The network's trunk has one bottleneck per stage (`init_resnet50(..., layers=(1, 1, 1, 1))`): the fine-tuning
differentiates through whatever trunk it is given, and a ResNet-50 costs minutes to compile here; ResNet-50
itself is checked against torch in test_resnet.py and test_regressors.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmocap_jax as fj
from fmocap_jax.integration import ExemplarConfig, exemplar_fine_tune, synthetic_clip
from fmocap_jax.regressors.frankmocap import BodyRegressor, Linear
from fmocap_jax.regressors.resnet import init_resnet50


pytestmark = pytest.mark.usefixtures("float32")  # the module in float32, as the pipeline runs it


def _random_body_net(key) -> BodyRegressor:
    k = jax.random.split(key, 6)
    lin = lambda key, i, o, s: Linear(jax.random.normal(key, (i, o)) * s, jnp.zeros(o))  # noqa: E731
    return BodyRegressor(
        resnet=init_resnet50(k[0], layers=(1, 1, 1, 1)), fc1=lin(k[1], 2205, 1024, 0.01), fc2=lin(k[2], 1024, 1024, 0.01),
        decpose=lin(k[3], 1024, 144, 1e-3), decshape=lin(k[4], 1024, 10, 1e-3), deccam=lin(k[5], 1024, 3, 1e-3),
        init_pose=jnp.tile(jnp.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0]), 24), init_shape=jnp.zeros(10),
        init_cam=jnp.array([0.9, 0.0, 0.0]))


def test_one_small_adam_step_lowers_the_loss_and_leaves_the_network_alone(embedded_model_path):
    model = fj.load_smplx(embedded_model_path)
    net = _random_body_net(jax.random.PRNGKey(0))
    # frame 0 of 6: the clip program test_integration_optimize uses (synthetic_clip compiles once per frame count)
    frame = jax.tree.map(lambda x: x[0], synthetic_clip(model, jax.random.PRNGKey(1), 6))
    image = jax.random.normal(jax.random.PRNGKey(2), (64, 64, 3))  # any size runs (global pooling)
    before = np.asarray(net.fc1.weight).copy()
    result = exemplar_fine_tune(model, ExemplarConfig(steps=2, learning_rate=1e-7), net, image,
                                frame.left_hand, frame.right_hand, frame.hands_present, frame.observation)
    losses = np.asarray(result.losses)
    assert losses.shape == (3,) and np.all(np.isfinite(losses))
    # Adam's first steps move every weight by ~lr against its gradient's sign: a descent direction.
    assert losses[1] < losses[0] and losses[2] < losses[0], losses
    np.testing.assert_array_equal(np.asarray(net.fc1.weight), before)  # the caller's net is untouched
    for leaf in jax.tree.leaves(result.whole_body):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    assert result.body.rotmats.shape == (24, 3, 3)
