"""Rotation conversions, written for one rotation and batched with `jax.vmap`.

Numerics: every function has finite values *and* finite, correct gradients at zero angle (the
small-angle branches use Taylor series behind a double `jnp.where`, so no NaN leaks into the
unused branch's gradient). `smplx` instead adds a hard-coded 1e-8 to the rotation vector before
taking its norm (`smplx/lbs.py::batch_rodrigues`); the two agree to ~1e-8, far below float32
parity tolerances.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

_SMALL = 1e-4  # below this squared angle the Taylor series is exact to float64 precision


def _sinc(x2: Float[Array, ""], x: Float[Array, ""]) -> Float[Array, ""]:
    """sin(x)/x given x and x**2, safe (value and gradient) at x = 0."""
    small = x2 < _SMALL
    x_safe = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 - x2 / 6.0 + x2 * x2 / 120.0, jnp.sin(x_safe) / x_safe)


def _safe_norm(v: Float[Array, "3"]) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """(|v|, |v|^2) with a finite gradient at v = 0 (the norm's gradient is taken as 0 there)."""
    n2 = jnp.dot(v, v)
    small = n2 < _SMALL**2
    return jnp.where(small, 0.0, jnp.sqrt(jnp.where(small, 1.0, n2))), n2


def skew(v: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """The cross-product matrix K with K @ w = v x w."""
    x, y, z = v
    zero = jnp.zeros_like(x)
    return jnp.stack([
        jnp.stack([zero, -z, y]),
        jnp.stack([z, zero, -x]),
        jnp.stack([-y, x, zero]),
    ])


def axis_angle_to_matrix(axis_angle: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """Rodrigues' formula, R = I + sinc(t) K + 0.5 sinc(t/2)^2 K^2 with K = skew(axis_angle).

    Written with `sinc` so that it has no division by the angle and no cancellation in
    1 - cos(t): exact and differentiable at zero angle.

    Args:
      axis_angle: (3,) rotation vector, radians (direction = axis, norm = angle).
    Returns:
      (3, 3) rotation matrix.
    Reference: smplx/lbs.py::batch_rodrigues (which uses |v + 1e-8| as the angle).
    """
    if axis_angle.shape != (3,):
        raise ValueError(f"axis_angle must have shape (3,), got {axis_angle.shape}; batch with jax.vmap")
    t2 = jnp.dot(axis_angle, axis_angle)
    small = t2 < _SMALL
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    t = jnp.where(small, 0.0, t)
    a = _sinc(t2, t)
    half = 0.5 * _sinc(t2 / 4.0, t / 2.0) ** 2  # (1 - cos t) / t^2
    k = skew(axis_angle)
    return jnp.eye(3, dtype=axis_angle.dtype) + a * k + half * (k @ k)


def matrix_to_quaternion(matrix: Float[Array, "3 3"]) -> Float[Array, "4"]:
    """Rotation matrix to unit quaternion (w, x, y, z) with w >= 0, by Shepperd's method.

    All four candidate formulas are evaluated and the best-conditioned one (largest diagonal
    term) is selected, so the result is accurate for every rotation, 0 and pi included.
    """
    m = matrix
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # Four times each quaternion component squared, one candidate per row.
    diag = jnp.stack([1.0 + tr, 1.0 + 2 * m[0, 0] - tr, 1.0 + 2 * m[1, 1] - tr, 1.0 + 2 * m[2, 2] - tr])
    candidates = jnp.stack([
        jnp.stack([diag[0], m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]),
        jnp.stack([m[2, 1] - m[1, 2], diag[1], m[1, 0] + m[0, 1], m[0, 2] + m[2, 0]]),
        jnp.stack([m[0, 2] - m[2, 0], m[1, 0] + m[0, 1], diag[2], m[2, 1] + m[1, 2]]),
        jnp.stack([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[2, 1] + m[1, 2], diag[3]]),
    ])
    best = jnp.argmax(diag)
    q = candidates[best] / (2.0 * jnp.sqrt(jnp.maximum(diag[best], 1e-12)))
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def quaternion_to_axis_angle(quaternion: Float[Array, "4"]) -> Float[Array, "3"]:
    """Unit quaternion (w, x, y, z) to a rotation vector with angle in [0, pi]."""
    q = jnp.where(quaternion[0] < 0, -quaternion, quaternion)
    w, v = q[0], q[1:]
    n, n2 = _safe_norm(v)
    small = n2 < _SMALL**2
    # angle / sin(angle/2) = 2 atan2(n, w) / n; near n = 0 it tends to 2/w (1 - n^2/(3 w^2)).
    w_safe = jnp.where(small, w, 1.0)
    factor = jnp.where(
        small,
        2.0 / w_safe * (1.0 - n2 / (3.0 * w_safe * w_safe)),
        2.0 * jnp.arctan2(n, w) / jnp.where(small, 1.0, n),
    )
    return factor * v


def matrix_to_axis_angle(matrix: Float[Array, "3 3"]) -> Float[Array, "3"]:
    """Rotation matrix to rotation vector (radians, angle in [0, pi]); robust near 0 and pi.

    Args:
      matrix: (3, 3) rotation matrix.
    Returns:
      (3,) rotation vector. At exactly pi the sign of the axis is arbitrary (both are correct).
    """
    if matrix.shape != (3, 3):
        raise ValueError(f"matrix must have shape (3, 3), got {matrix.shape}; batch with jax.vmap")
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def _normalize(v: Float[Array, "3"], eps: float = 1e-12) -> Float[Array, "3"]:
    """v / max(|v|, eps), as torch.nn.functional.normalize."""
    return v / jnp.maximum(jnp.linalg.norm(v), eps)


def rot6d_to_matrix(rot6d: Float[Array, "6"]) -> Float[Array, "3 3"]:
    """SPIN's 6D representation to a rotation matrix (Gram-Schmidt on two columns).

    The 6 numbers are the 3x2 block of the first two matrix *columns*, row-major
    (`x.view(-1, 3, 2)` in SPIN): column 0 = rot6d[0::2], column 1 = rot6d[1::2].

    Args:
      rot6d: (6,) unnormalised representation.
    Returns:
      (3, 3) rotation matrix with columns b1, b2, b1 x b2.
    Reference: SPIN/FrankMocap `rot6d_to_rotmat`.
    """
    if rot6d.shape != (6,):
        raise ValueError(f"rot6d must have shape (6,), got {rot6d.shape}; batch with jax.vmap")
    block = rot6d.reshape(3, 2)
    a1, a2 = block[:, 0], block[:, 1]
    b1 = _normalize(a1)
    b2 = _normalize(a2 - jnp.dot(b1, a2) * b1)
    b3 = jnp.cross(b1, b2)
    return jnp.stack([b1, b2, b3], axis=-1)


def matrix_to_rot6d(matrix: Float[Array, "3 3"]) -> Float[Array, "6"]:
    """The inverse of `rot6d_to_matrix` for rotation matrices: the first two columns, row-major."""
    return matrix[:, :2].reshape(6)


def random_rotation_vectors(key: jax.Array, shape: tuple[int, ...], max_angle: float = jnp.pi) -> Array:
    """Random rotation vectors of shape (*shape, 3) with uniform directions and angles in [0, max_angle)."""
    k1, k2 = jax.random.split(key)
    axis = jax.random.normal(k1, (*shape, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * jax.random.uniform(k2, (*shape, 1), maxval=max_angle)


def perturb_rotations(key: jax.Array, rotvecs: Float[Array, "*batch 3"], degrees: float) -> Float[Array, "*batch 3"]:
    """Each rotation vector composed (on the right) with a rotation of exactly `degrees` about a
    uniformly random axis: a regressor-like error of known size, for synthetic data."""
    axis = jax.random.normal(key, rotvecs.shape, rotvecs.dtype)
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    noise = jax.vmap(axis_angle_to_matrix)(axis.reshape(-1, 3) * jnp.deg2rad(jnp.asarray(degrees, rotvecs.dtype)))
    base = jax.vmap(axis_angle_to_matrix)(rotvecs.reshape(-1, 3))
    return jax.vmap(matrix_to_axis_angle)(base @ noise).reshape(rotvecs.shape)
