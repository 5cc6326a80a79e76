"""The masked batch mean the training losses share."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["masked_mean"]


def masked_mean(values: Float[Array, "B"], mask: Float[Array, "B"]) -> Float[Array, ""]:
    """`sum(mask * values) / max(sum(mask), 1)`: the mean over the examples that carry an annotation
    (0, not NaN, when none does)."""
    return jnp.sum(mask * values) / jnp.maximum(jnp.sum(mask), 1.0)
