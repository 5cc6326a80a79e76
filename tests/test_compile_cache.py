"""The commands' persistent compilation cache: on by default in `$FMOCAP_CACHE/xla`, off with
`--no-compile-cache` or `FMOCAP_NO_COMPILE_CACHE`, a one-line warning where it cannot be written;
the progress line's compiling note; the modules' batch buckets.

The commands run in-process (`cli.main`) with the pipeline replaced by a stand-in that compiles one
program of a shape nothing else uses (so XLA really compiles it, whatever this process compiled
before): what the cache then holds is what the command's settings made it keep. JAX's settings are
process-wide: each test checks that `main` puts them back, and the fixture restores them anyway.
`experiments/bench_startup.py` runs the real `fmocap run` twice in fresh processes.
"""

from __future__ import annotations

import io
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax import cli
from fmocap_jax.pipeline.modules import BATCH_QUANTUM, batch_bucket
from fmocap_jax.pipeline.progress import COMPILING, COMPILING_CACHED, CompileCount, RunProgress

_OPTIONS = ("jax_enable_compilation_cache", "jax_compilation_cache_dir",
            "jax_persistent_cache_min_compile_time_secs", "jax_persistent_cache_min_entry_size_bytes")
_sizes = itertools.count(1013)  # a new shape per compile: never in this process's caches


def _compile_something() -> CompileCount:
    """Compile (and run) one new program; returns what was built."""
    with CompileCount() as count:
        size = next(_sizes)
        jax.block_until_ready(jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * 3.0))(jnp.ones(size)))
    return count


@pytest.fixture
def jax_settings():
    """JAX's cache settings as they were before the test, put back after it."""
    from jax.experimental.compilation_cache import compilation_cache

    before = {name: getattr(jax.config, name) for name in _OPTIONS}
    yield before
    for name, value in before.items():
        jax.config.update(name, value)
    compilation_cache.reset_cache()


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch, jax_settings):
    """`$FMOCAP_CACHE` an empty folder, no cache folder given to JAX; the stand-in `fmocap run`
    (compiles one program, records whether the cache was on)."""
    monkeypatch.setenv("FMOCAP_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("FMOCAP_NO_COMPILE_CACHE", raising=False)
    for name in ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"):
        monkeypatch.delenv(name, raising=False)
    jax.config.update("jax_compilation_cache_dir", None)
    seen = {}

    def stand_in(args):
        seen["cache_on"] = bool(jax.config.jax_enable_compilation_cache)
        seen["compiled"] = _compile_something()
        return 0

    monkeypatch.setattr(cli, "_run", stand_in)
    return tmp_path / "cache" / "xla", seen


def _entries(folder) -> list:
    return [p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")] if folder.is_dir() else []


def test_the_cache_is_on_by_default_in_the_project_cache_folder(fresh_cache, tmp_path, jax_settings):
    folder, seen = fresh_cache
    assert cli.main(["run", str(tmp_path / "photo.png"), "--out", str(tmp_path / "out")]) == 0
    assert seen["cache_on"] and sum(seen["compiled"].compiled.values()) >= 1
    assert len(_entries(folder)) >= 1  # the program compiled during the command is kept
    assert {name: getattr(jax.config, name) for name in _OPTIONS} == {**jax_settings, "jax_compilation_cache_dir": None}


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_the_cache_can_be_turned_off(fresh_cache, tmp_path, monkeypatch, how):
    folder, seen = fresh_cache
    argv = ["run", str(tmp_path / "photo.png"), "--out", str(tmp_path / "out")]
    if how == "flag":
        argv.append("--no-compile-cache")
    else:
        monkeypatch.setenv("FMOCAP_NO_COMPILE_CACHE", "1")
    assert cli.main(argv) == 0
    assert not seen["cache_on"] and sum(seen["compiled"].compiled.values()) >= 1
    assert _entries(folder) == []


def test_an_unwritable_cache_folder_is_one_warning_and_the_command_goes_on(fresh_cache, tmp_path, monkeypatch,
                                                                          capsys):
    folder, seen = fresh_cache
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder would be")
    monkeypatch.setenv("FMOCAP_CACHE", str(blocker))
    assert cli.main(["run", str(tmp_path / "photo.png"), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("fmocap: warning: the compile cache") and str(blocker) in err[0], err
    assert not seen["cache_on"]


def test_a_folder_given_to_jax_is_kept(fresh_cache, tmp_path):
    folder, seen = fresh_cache
    given = tmp_path / "given"
    jax.config.update("jax_compilation_cache_dir", str(given))  # as JAX_COMPILATION_CACHE_DIR does
    assert cli.main(["run", str(tmp_path / "photo.png"), "--out", str(tmp_path / "out")]) == 0
    assert len(_entries(given)) >= 1 and _entries(folder) == []
    assert jax.config.jax_compilation_cache_dir == str(given)


def test_every_command_that_compiles_takes_the_flag():
    parser = cli.build_parser()
    for argv in (["run", "x", "--out", "y"], ["live", "--camera", "0"], ["view", "d"], ["demo"]):
        assert parser.parse_args([*argv, "--no-compile-cache"]).no_compile_cache
        assert not parser.parse_args(argv).no_compile_cache


@pytest.mark.parametrize("cache_on", [True, False])
def test_the_progress_line_says_when_it_compiles(cache_on, tmp_path, jax_settings):
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_enable_compilation_cache", cache_on)
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    compilation_cache.reset_cache()
    stream = io.StringIO()
    progress = RunProgress(stream=stream)
    progress.begin("frames", 2, "frames", first_step="first chunk")
    _compile_something()
    progress.advance(1)
    _compile_something()  # another step that compiles says so again
    progress.end()
    lines = stream.getvalue().splitlines()
    notes = [line for line in lines if line.startswith("fmocap: frames: compiling")]
    assert notes[0] == f"fmocap: frames: {COMPILING_CACHED if cache_on else COMPILING}", lines
    assert len(notes) == 2  # once per step that compiles


def test_batch_buckets_are_few():
    """The padded batch sizes (`batch_bucket`): photos of 1-8 people use two body batches and three
    hand batches; chunks of 8 frames with up to 4 people a frame (32) four body batches."""
    assert sorted({batch_bucket(n, BATCH_QUANTUM) for n in range(1, 9)}) == [4, 8]
    assert sorted({batch_bucket(2 * n, BATCH_QUANTUM) for n in range(1, 9)}) == [4, 8, 16]
    assert sorted({batch_bucket(n, BATCH_QUANTUM) for n in range(1, 33)}) == [4, 8, 16, 32]
    assert sorted({batch_bucket(n, 1) for n in range(1, 9)}) == [1, 2, 4, 8]
    assert all(batch_bucket(n, q) >= n for n in range(0, 100) for q in (1, 4, 8))
    assert np.all(np.diff([batch_bucket(n, 4) for n in range(1, 100)]) >= 0)
