"""The pieces around a training run that need no network: the data order, logs, the progress bar, the
dataset registry, the experiment scripts' command lines and the table collector."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmocap_jax.errors import DatasetError
from fmocap_jax.training.datasets import open_hand_dataset, open_hand_eval_samples
from fmocap_jax.training.experiments import HAND_PRESETS, TABLE_ROWS
from fmocap_jax.training.run_log import CsvLog, JsonlLog, ProgressBar
from fmocap_jax.training.streams import DataOrder, MixedStream

ROOT = Path(__file__).resolve().parents[1]


def _stream(sizes, weights, seed=0, reject=()):
    datasets = [[(d, i) for i in range(n)] for d, n in enumerate(sizes)]
    return MixedStream(datasets, weights, lambda s, rng: None if s in reject else (s, rng.integers(1 << 30)),
                       lambda xs: xs, seed=seed)


def test_each_epoch_visits_every_sample_once_and_weights_set_the_mix():
    stream = _stream([5, 200], [1.0, 1.0])
    batch, order = stream.next_batch(stream.start(), 400)
    small = [s for (s, _) in batch if s[0] == 0]
    assert abs(len(small) - 200) < 40  # equal weights: half the draws
    counts = np.bincount([i for (_, i) in small], minlength=5)
    full_epochs = len(small) // 5
    assert counts.min() >= full_epochs and counts.max() <= full_epochs + 1  # epoch by epoch
    assert order.examples == 400 and sum(order.draws) == 400

    skewed = _stream([50, 50], [3.0, 1.0])
    batch, _ = skewed.next_batch(skewed.start(), 800)
    share = np.mean([s[0] == 0 for (s, _) in batch])
    assert share == pytest.approx(0.75, abs=0.05)


def test_the_order_resumes_exactly_and_skips_are_replaced():
    stream = _stream([7, 5], [1.0, 2.0], seed=3, reject={(1, 2)})
    whole, end = stream.next_batch(stream.start(), 12)
    first, mid = stream.next_batch(stream.start(), 5)
    mid = DataOrder.from_json(json.loads(json.dumps(mid.to_json())))  # through a checkpoint's JSON
    rest, end2 = stream.next_batch(mid, 7)
    assert first + rest == whole  # the same samples and the same augmentation draws
    assert end == end2
    assert all(s != (1, 2) for (s, _) in whole) and end.skipped >= 1
    assert end.examples == 12 + end.skipped
    with pytest.raises(ValueError, match="weight"):
        _stream([3], [0.0])


def test_logs_truncate_to_the_checkpoint_and_ignore_a_torn_line(tmp_path):
    log = JsonlLog(tmp_path / "log.jsonl")
    for step in range(1, 6):
        log.append({"step": step, "loss": np.float32(1.0 / step), "nan": float("nan")})
    with open(log.path, "a") as fh:
        fh.write('{"step": 6, "lo')  # killed mid-write
    assert [r["step"] for r in log.records()] == [1, 2, 3, 4, 5]
    assert log.records()[0]["nan"] is None
    log.truncate_after(3)
    assert [r["step"] for r in log.records()] == [1, 2, 3]
    csv = CsvLog(tmp_path / "eval.csv", ["step", "dataset", "auc"])
    for step in (0, 10, 20):
        csv.append({"step": step, "dataset": "x", "auc": 0.5, "extra": 1})
    csv.truncate_after(10)
    assert (tmp_path / "eval.csv").read_text().splitlines() == ["step,dataset,auc", "0,x,0.5", "10,x,0.5"]


def test_progress_bar_prints_rate_and_loss():
    out = io.StringIO()
    bar = ProgressBar(20, stream=out)
    for step in range(1, 21):
        bar.update(step, 0.5)
    lines = out.getvalue().splitlines()
    assert lines[-1].startswith("[####################] 20/20") and "step/s" in lines[-1] and "loss 0.5" in lines[-1]
    assert 2 <= len(lines) <= 12  # not a line per step off a terminal


def test_dataset_registry_errors_are_one_line(tmp_path):
    with pytest.raises(DatasetError, match="needs --data-root"):
        open_hand_dataset("freihand", None)
    with pytest.raises(DatasetError, match="no folder"):
        open_hand_dataset("rhd", tmp_path)
    with pytest.raises(DatasetError, match="unknown dataset"):
        open_hand_dataset("nope", tmp_path)
    with pytest.raises(DatasetError, match="name:split"):
        open_hand_eval_samples("stb", tmp_path)


def test_presets_cover_the_papers_tables():
    for table, rows in TABLE_ROWS.items():
        for _, preset in rows:
            assert preset in HAND_PRESETS, (table, preset)
    assert len(TABLE_ROWS["table2"]) == 4 and len(TABLE_ROWS["table3"]) == 8 and len(TABLE_ROWS["table4"]) == 5
    assert not HAND_PRESETS["table2-no-shape-params"].use_shape
    assert HAND_PRESETS["table2-no-data-augment"].augmentation == "none"
    assert {d for d, _ in HAND_PRESETS["table2-less-datasets"].datasets} == {"mtc", "stb", "rhd"}
    full = HAND_PRESETS["table2-full"]
    assert full.learning_rate == 1e-4 and full.image_size == 224
    assert tuple(full.weights) == (10.0, 100.0, 10.0, 0.1)


def _script(name, *args):
    return subprocess.run([sys.executable, str(ROOT / "experiments" / name), *args], capture_output=True,
                          text=True, timeout=300, cwd=str(ROOT))


def test_scripts_refuse_bad_input_in_one_line(tmp_path):
    listed = _script("train_hand.py", "--list")
    assert listed.returncode == 0 and "table4-full" in listed.stdout and "smoke" in listed.stdout
    for proc in (_script("train_hand.py", "--preset", "nope"),
                 _script("train_body.py", "--preset", "nope"),
                 _script("train_hand.py", "--preset", "table2-full", "--out", str(tmp_path / "r")),
                 _script("eval_hand.py", "--checkpoint", str(tmp_path / "missing.npz"), "--sets", "synthetic:val")):
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr


def test_tables_collect_runs_in_the_papers_layout(tmp_path):
    runs = tmp_path / "runs"
    (runs / "table2-full").mkdir(parents=True)
    (runs / "table2-full" / "eval_final.json").write_text(json.dumps({"sets": {
        "stb:test": {"auc_20_50_hand3d_slice": 0.9921, "auc_20_50_linspace": 0.99},
        "rhd:evaluation": {"auc_20_50_hand3d_slice": 0.934},
        "mpii_nzsl:manual_test": {"auc_2d_0_30": 0.655}}}))
    (runs / "table4-none").mkdir()
    (runs / "table4-none" / "results.json").write_text(json.dumps({"finished": True, "evals": [
        {"step": 0, "dataset": "mpii_nzsl:manual_test", "auc_2d_0_30": 0.1},
        {"step": 9, "dataset": "mpii_nzsl:manual_test", "auc_2d_0_30": 0.608}]}))
    proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "hand_tables.py"), "--runs", str(runs)],
                          capture_output=True, text=True, timeout=120, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr
    assert "| Ours | 0.992 | 0.934 | 0.655 |" in proc.stdout
    assert "| Ours-less-datasets | - | - | - |" in proc.stdout
    assert "|  |  |  |  |  | 0.608 |" in proc.stdout  # table 4, no augmentation: the last evaluation
    assert "| x | x | x | x | x | - |" in proc.stdout  # table 3's full set, not run yet
