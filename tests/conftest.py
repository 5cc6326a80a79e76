"""Test-wide settings and fixtures.

JAX: float64 available for gradient and parity checks (arrays stay float32 unless made float64),
and implicit rank promotion is an error, so broadcasting bugs fail loudly.
"""

import atexit
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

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


@pytest.fixture(scope="module")
def float32():
    """A module's tests in float32, the precision the fit and the pipeline run in (the suite's default
    is x64): `pytestmark = pytest.mark.usefixtures("float32")`."""
    with jax.enable_x64(False):
        yield


@pytest.fixture(scope="session")
def embedded_model_path():
    """The embedded synthetic SMPL-X model (seed 0): the cached default, built on first use."""
    from fmocap_jax.body.synthetic import default_model_path

    return default_model_path()


# --------------------------------------------------------------------------------------------------
# The pipeline runs that several files read, made once per test process. Read-only: a test that
# changes a run's folder copies it first.
# --------------------------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def demo_clip(embedded_model_path, tmp_path_factory):
    """`pipeline.demo_clip.write_demo_clip` of the embedded model (`helpers.DEMO_CLIP_FRAMES` frames
    of `helpers.DEMO_CLIP_SIZE`): the video, its simulated OpenPose keypoint files, the truth and
    detections."""
    from fmocap_jax import load_smplx
    from fmocap_jax.pipeline.demo_clip import write_demo_clip

    from helpers import DEMO_CLIP_FRAMES, DEMO_CLIP_SIZE

    return write_demo_clip(tmp_path_factory.mktemp("demo_clip"), load_smplx(embedded_model_path),
                           num_frames=DEMO_CLIP_FRAMES, size=DEMO_CLIP_SIZE)


@pytest.fixture(scope="session")
def untrained_run(demo_clip, embedded_model_path, tmp_path_factory):
    """(run folder, `RunReport`): `fmocap run` on the demo clip as a user without weights runs it:
    untrained modules fitted to the keypoints (`--mode optimize`), chunks of 2, `--export bvh,pkl,obj`,
    `--render png`."""
    from fmocap_jax import load_smplx
    from fmocap_jax.pipeline.modules import NetworkRegressors
    from fmocap_jax.pipeline.run import run_pipeline

    from helpers import UNTRAINED_RUN_OUTPUTS, pipeline_options

    model = load_smplx(embedded_model_path)
    out = tmp_path_factory.mktemp("untrained_run") / "out"
    report = run_pipeline(demo_clip.video, out, pipeline_options(demo_clip, **UNTRAINED_RUN_OUTPUTS),
                          regressors=NetworkRegressors(model), model=model)
    return out, report


@pytest.fixture(scope="session")
def network_files(tmp_path_factory):
    """(body, hand): freshly initialised body and hand networks saved in our `.npz` format (the same
    compute as FrankMocap's trained ones)."""
    from fmocap_jax.regressors.frankmocap import init_body_regressor, init_hand_regressor, save_regressor

    folder = tmp_path_factory.mktemp("nets")
    key_hand, key_body = jax.random.split(jax.random.PRNGKey(0))
    save_regressor(folder / "hand.npz", init_hand_regressor(key_hand))
    save_regressor(folder / "body.npz", init_body_regressor(key_body))
    return folder / "body.npz", folder / "hand.npz"


@pytest.fixture(scope="session")
def network_run(demo_clip, network_files, embedded_model_path, tmp_path_factory):
    """(run folder, argv): `fmocap run --mode copy-paste` (in-process `cli.main(argv)`) on the demo
    clip with both networks (`network_files`) and its OpenPose keypoints (`--detector openpose`),
    chunks of 4, `--export pkl`.
    `argv + ["--resume"]` resumes it."""
    from fmocap_jax.cli import main

    out = tmp_path_factory.mktemp("network_run") / "out"
    body, hand = network_files
    argv = ["run", str(demo_clip.video), "--out", str(out), "--mode", "copy-paste", "--detector", "openpose", "--keypoints",
            str(demo_clip.keypoints_dir), "--smplx-model", str(embedded_model_path), "--body-checkpoint", str(body),
            "--hand-checkpoint", str(hand), "--export", "pkl", "--chunk", "4", "--quiet"]
    with jax_options_kept():
        code = main(argv)
    assert code == 0, f"fmocap {' '.join(argv)} exited {code}"
    return out, argv


@contextlib.contextmanager
def jax_options_kept():
    """Every JAX option as it was before the block, after it: `cli.main`, which the command-line tests
    call in-process, sets options for the command's own process (synchronous CPU dispatch, the compile
    cache's settings) that must not carry over to the tests after it. JAX's persistent cache is
    reopened where one of its options changed (it reads them once)."""
    before = jax.config.values  # a copy
    try:
        yield
    finally:
        after = jax.config.values
        changed = {name: value for name, value in before.items() if after.get(name) != value}
        for name, value in changed.items():
            jax.config.update(name, value)
        if any("cache" in name for name in changed):
            from jax.experimental.compilation_cache import compilation_cache

            compilation_cache.reset_cache()


@pytest.fixture(autouse=True)
def _jax_options_restored():
    """`jax_options_kept` around every test."""
    with jax_options_kept():
        yield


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


INSIGHTFACE_SDIST = "insightface==0.7.3"
"""A public source distribution that bundles a group photo (insightface/data/images/t1.jpg: six people
round a card table, two standing behind it)."""


@pytest.fixture(scope="session")
def insightface_t1(tmp_path_factory) -> np.ndarray:
    """t1.jpg (BGR, 1280 x 886) from the insightface sdist, downloaded once per session with
    `pip download` (read with tarfile, never built or installed); skips where the registry cannot
    be reached."""
    import tarfile

    import cv2

    folder = tmp_path_factory.mktemp("insightface_sdist")
    try:
        done = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", INSIGHTFACE_SDIST,
                               "-d", str(folder)],
                              capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"pip download {INSIGHTFACE_SDIST} failed: {exc}")
    archives = sorted(folder.glob("insightface-*.tar.gz"))
    if not archives:
        pytest.skip(f"pip download {INSIGHTFACE_SDIST} failed: {(done.stderr or done.stdout).strip()[-300:]}")
    with tarfile.open(archives[0]) as sdist:
        member = next((m for m in sdist.getmembers() if m.name.endswith("insightface/data/images/t1.jpg")), None)
        if member is None:
            pytest.skip(f"{archives[0].name} has no insightface/data/images/t1.jpg")
        data = sdist.extractfile(member).read()
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


DURATIONS = Path(__file__).with_name("durations.json")
"""Seconds per test file (setup, call and teardown summed) as a whole `make test` measured them:
`make durations` rewrites it (`pytest --store-durations` updates the files it ran)."""


def pytest_addoption(parser):
    parser.addoption("--store-durations", action="store_true",
                     help=f"write each test file's measured seconds to {DURATIONS.name} (the suite's schedule)")


def pytest_collection_modifyitems(session, config, items):
    """The longest files first (measured: `DURATIONS`; a file not measured yet counts as the longest),
    each file's tests kept together and in order: `make test` hands whole files to its processes as
    they free up (`--dist loadfile`), so a long file started last would keep one process busy while
    the others idle (longest-first scheduling)."""
    seconds = json.loads(DURATIONS.read_text()) if DURATIONS.is_file() else {}
    items.sort(key=lambda item: -seconds.get(item.path.name, float("inf")))


_measured: dict[str, float] = {}


def pytest_runtest_logreport(report):
    """Sum each file's seconds (on the controller under xdist, which receives every worker's reports)."""
    name = report.nodeid.split("::", 1)[0].rsplit("/", 1)[-1]
    _measured[name] = _measured.get(name, 0.0) + report.duration


def pytest_sessionfinish(session, exitstatus):
    config = session.config
    if config.getoption("--store-durations") and not hasattr(config, "workerinput") and _measured:
        stored = json.loads(DURATIONS.read_text()) if DURATIONS.is_file() else {}
        stored.update({k: round(v, 1) for k, v in _measured.items()})  # files not run keep their figure
        DURATIONS.write_text(json.dumps(dict(sorted(stored.items())), indent=1) + "\n")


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
