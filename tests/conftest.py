"""Test-wide settings and fixtures.

JAX: float64 available for gradient and parity checks (arrays stay float32 unless made float64),
and implicit rank promotion is an error, so broadcasting bugs fail loudly.
"""

import atexit
import os
import shutil
import tempfile

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

# One persistent compilation cache for the run (a fresh folder unless JAX_COMPILATION_CACHE_DIR is set):
# a program compiled again (another jit of the same function, the same training step of a resumed run)
# is loaded instead of compiled, and the notebooks' kernels and the tests' subprocesses inherit it.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="fmocap_jax_test_cache_")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])


@pytest.fixture(scope="session")
def embedded_model_path():
    """The embedded synthetic SMPL-X model (seed 0): the cached default, built on first use."""
    from fmocap_jax.body.synthetic import default_model_path

    return default_model_path()
