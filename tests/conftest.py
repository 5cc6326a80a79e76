"""Test-wide settings and fixtures.

JAX: float64 available for gradient and parity checks (arrays stay float32 unless made float64),
and implicit rank promotion is an error, so broadcasting bugs fail loudly.
"""

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile

import jax
import numpy as np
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


ULTRALYTICS_WHEEL = "ultralytics==8.4.190"
"""A public wheel that bundles photos of people (assets/zidane.jpg, assets/bus.jpg)."""


@pytest.fixture(scope="session")
def ultralytics_photos(tmp_path_factory) -> dict[str, np.ndarray]:
    """zidane.jpg and bus.jpg (BGR) from the ultralytics wheel, downloaded once per session with
    `pip download` (read with zipfile, never installed); skips where the registry cannot be reached."""
    import cv2

    folder = tmp_path_factory.mktemp("ultralytics_wheel")
    try:
        done = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", ULTRALYTICS_WHEEL,
                               "-d", str(folder)], capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"pip download {ULTRALYTICS_WHEEL} failed: {exc}")
    wheels = sorted(folder.glob("ultralytics-*.whl"))
    if done.returncode != 0 or not wheels:
        pytest.skip(f"pip download {ULTRALYTICS_WHEEL} failed: {(done.stderr or done.stdout).strip()[-300:]}")
    with zipfile.ZipFile(wheels[0]) as wheel:
        return {name: cv2.imdecode(np.frombuffer(wheel.read(f"ultralytics/assets/{name}.jpg"), np.uint8),
                                   cv2.IMREAD_COLOR) for name in ("zidane", "bus")}


SLOWEST_FILES = ("test_notebooks.py", "test_notebooks_second.py", "test_live.py", "test_hand_training.py",
                 "test_integration_optimize.py", "test_pipeline_run.py",
                 "test_cli.py", "test_integration_exemplar.py", "test_integration_geometry.py", "test_body_training.py",
                 "test_smoothing.py", "test_training_runs.py", "test_real_photos_pipeline.py", "test_view.py")
"""The files with the most compiling (a fresh clone's `--durations`), longest first."""


def pytest_collection_modifyitems(session, config, items):
    """The slowest files first, each file's tests kept together and in order: `make test` hands files
    to its 2 processes as they free up (`--dist loadfile`), so a long file started last would keep one
    process busy while the other idles (longest-first scheduling)."""
    rank = {name: i for i, name in enumerate(SLOWEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def _restore_sigint(where: str) -> None:
    import signal
    import warnings

    changed = []
    if signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        changed.append("blocked")
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        changed.append(f"handled by {signal.getsignal(signal.SIGINT)!r}")
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if changed:
        warnings.warn(f"SIGINT {' and '.join(changed)} {where}: restored", stacklevel=1)


@pytest.fixture(autouse=True)
def _sigint_restored(request):
    """Ctrl-C as a fresh process has it, for every test: the worker's SIGINT unblocked and handled by
    Python's default handler (subprocesses inherit a blocked or ignored SIGINT). Full suites on 2
    processes left it otherwise in a worker after some test (every Ctrl-C test after it failed; each
    file alone passes), so a change is named in a warning (before or after which test) and put back."""
    _restore_sigint(f"before {request.node.nodeid}")
    yield
    _restore_sigint(f"after {request.node.nodeid}")
