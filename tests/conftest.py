"""Test-wide settings and fixtures.

JAX: float64 available for gradient and parity checks (arrays stay float32 unless made float64),
and implicit rank promotion is an error, so broadcasting bugs fail loudly.
"""

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def embedded_model_path():
    """The embedded synthetic SMPL-X model (seed 0): the cached default, built on first use."""
    from fmocap_jax.body.synthetic import default_model_path

    return default_model_path()
