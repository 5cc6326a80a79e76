"""The training run: an interrupted and resumed run equals an uninterrupted one; 2 devices equal 1;
checkpoints refuse the wrong run; the optimiser leaves BN statistics and buffers to the step.

The runs train a trunk of one bottleneck per stage (`resnet_layers=(1, 1, 1, 1)`, `--resnet-layers 1,1,1,1`):
they test the machinery around the network, which is the same for every depth; ResNet-50 itself is
checked against torch in test_resnet.py and test_regressors.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.body.body_model import load_smplx
from fmocap_jax.errors import TrainingStateError
from fmocap_jax.training.checkpoints import load_checkpoint, save_checkpoint
from fmocap_jax.training.hand_recipe import HandTrainConfig, train_hand
from fmocap_jax.training.loop import OptimizerConfig, init_train_state, make_optimizer, trainable_mask
from fmocap_jax.training.samples import HandSample

ROOT = Path(__file__).resolve().parents[1]


class TinyHands:
    """Random images with random hand-like keypoints; some samples with 3D and pose, one left."""

    def __init__(self, name: str, n: int, seed: int):
        self.name, self.n, self.seed = name, n, seed

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        rng = np.random.default_rng([self.seed, i])
        image = rng.integers(0, 255, (40, 48, 3), dtype=np.uint8)
        kp2d = (rng.uniform(10, 30, (21, 2))).astype(np.float32)
        kp3d = (rng.normal(0, 0.03, (21, 3)) + [0, 0, 0.5]).astype(np.float32) if i % 2 == 0 else None
        pose = rng.normal(0, 0.3, (15, 3)).astype(np.float32) if i % 3 == 0 else None
        return HandSample(image=image, keypoints_2d=kp2d, visible=rng.random(21) > 0.2,
                          side="left" if i == 1 else "right", keypoints_3d=kp3d, hand_pose=pose,
                          dataset=self.name, sample_id=str(i))


CONFIG = HandTrainConfig(name="test", datasets=(("a", 1.0), ("b", 2.0)), augmentation="full", image_size=32,
                         batch_size=4, steps=4, log_every=1, eval_every=100, checkpoint_every=100,
                         clip_norm=10.0, resnet_layers=(1, 1, 1, 1))


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


def _datasets():
    return [TinyHands("a", 7, 1), TinyHands("b", 5, 2)]


def _leaves(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: np.array(data[k]) for k in data.files if k != "__metadata__"}


def _log(path):
    return [{k: v for k, v in r.items() if k != "steps_per_s"}
            for r in map(json.loads, Path(path).read_text().splitlines())]


def test_resumed_run_equals_uninterrupted(model, tmp_path):
    full = train_hand(CONFIG, tmp_path / "full", model, _datasets(), progress=False)
    assert full["finished"] and full["steps"] == 4
    part = train_hand(CONFIG, tmp_path / "part", model, _datasets(), progress=False, stop_after=2)
    assert not part["finished"] and part["steps"] == 2
    assert not (tmp_path / "part" / "hand_regressor.npz").exists()
    rest = train_hand(CONFIG, tmp_path / "part", model, _datasets(), progress=False)
    assert rest["finished"] and rest["steps"] == 4

    a, b = _leaves(tmp_path / "full" / "checkpoint.npz"), _leaves(tmp_path / "part" / "checkpoint.npz")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert _log(tmp_path / "full" / "train_log.jsonl") == _log(tmp_path / "part" / "train_log.jsonl")
    assert rest["loss_first"] == full["loss_first"] and rest["loss_last"] == full["loss_last"]
    assert np.isfinite(full["loss_last"])
    # the trained network is saved in the pipeline's format
    assert (tmp_path / "full" / "hand_regressor.npz").exists()

    # a run folder of another configuration is refused in one line
    other = HandTrainConfig(**{**CONFIG.__dict__, "learning_rate": 5e-5})
    with pytest.raises(TrainingStateError, match="another configuration"):
        train_hand(other, tmp_path / "full", model, _datasets(), progress=False)
    # a corrupt checkpoint too
    (tmp_path / "part" / "checkpoint.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(TrainingStateError, match="not a readable training checkpoint"):
        train_hand(CONFIG, tmp_path / "part", model, _datasets(), progress=False)


def test_optimizer_never_moves_buffers_and_checkpoint_round_trips(tmp_path):
    params = {"resnet": {"bn1": {"weight": jnp.ones(3), "running_mean": jnp.zeros(3)}},
              "mean_params": jnp.ones(2), "w": jnp.ones(2)}
    mask = trainable_mask(params)
    assert mask["w"] and mask["resnet"]["bn1"]["weight"]
    assert not mask["mean_params"] and not mask["resnet"]["bn1"]["running_mean"]
    opt = make_optimizer(params, OptimizerConfig(learning_rate=0.1, clip_norm=1.0))
    state = init_train_state(params, opt)
    grads = jax.tree.map(lambda x: 100.0 * jnp.ones_like(x), params)
    updates, _ = opt.update(grads, state.opt_state, params)
    assert float(jnp.abs(updates["mean_params"]).max()) == 0.0
    assert float(jnp.abs(updates["resnet"]["bn1"]["running_mean"]).max()) == 0.0
    np.testing.assert_allclose(np.asarray(updates["w"]), -0.1, rtol=1e-5)  # Adam's first step: -lr sign(g)

    save_checkpoint(tmp_path / "c.npz", state, fingerprint="abc", data_order={"examples": 3})
    back, meta = load_checkpoint(tmp_path / "c.npz", state, fingerprint="abc")
    assert meta["data_order"] == {"examples": 3}
    for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(TrainingStateError, match="do not match"):
        load_checkpoint(tmp_path / "c.npz", {"other": jnp.zeros(1)}, fingerprint="abc")
    with pytest.raises(TrainingStateError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.npz", state, fingerprint="abc")


_TWO_DEVICES = textwrap.dedent("""
    import contextlib, io, json, sys
    import jax, numpy as np
    sys.path.insert(0, {experiments!r})
    import train_hand
    assert len(jax.devices()) == 2, jax.devices()
    lines = {{}}
    for n in (1, 2):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = train_hand.main(["--preset", "smoke", "--steps", "2", "--devices", str(n), "--json",
                                    "--resnet-layers", "1,1,1,1", "--no-progress", "--model", {model!r},
                                    "--out", {tmp!r} + f"/d{{n}}"])
        assert code == 0, code
        lines[n] = json.loads(out.getvalue().strip().splitlines()[-1])  # the contract: JSON on the last line
    # a real Ctrl-C: SIGINT arrives during the first step; the run saves at step 1 and exits 130, the
    # same command resumes and finishes; its parameters must be the uninterrupted run's, bit for bit
    import os, signal
    from fmocap_jax.training import runner
    make_step = runner.make_train_step
    def interrupting(*args, **kwargs):
        step = make_step(*args, **kwargs)
        def first(state, batch):
            os.kill(os.getpid(), signal.SIGINT)
            runner.make_train_step = make_step
            return step(state, batch)
        return first
    runner.make_train_step = interrupting
    argv = ["--preset", "smoke", "--steps", "2", "--devices", "1", "--json", "--no-progress",
            "--resnet-layers", "1,1,1,1", "--model", {model!r}, "--out", {tmp!r} + "/d1i"]
    with contextlib.redirect_stdout(io.StringIO()):
        first_code = train_hand.main(argv)
        second_code = train_hand.main(argv)
    c = np.load({tmp!r} + "/d1i/checkpoint.npz")
    a = np.load({tmp!r} + "/d1/checkpoint.npz"); b = np.load({tmp!r} + "/d2/checkpoint.npz")
    resumed_equal = all(np.array_equal(a[k], c[k]) for k in a.files if k != "__metadata__")
    # Adam moves a weight by about lr a step whatever the gradient's size, so a near-zero gradient whose
    # sign rounds differently moves it by up to 2 lr a step: that much is allowed on top of 1e-3 relative.
    lr, steps = 3e-4, 2
    excess = [float(max(np.max(np.abs(a[k] - b[k])) - 2 * lr * steps, 0.0) / (np.max(np.abs(a[k])) + 1e-12))
              for k in a.files if k != "__metadata__" and a[k].size]
    logs = [[json.loads(line) for line in open({tmp!r} + f"/d{{n}}/train_log.jsonl")] for n in (1, 2)]
    saved = np.load({tmp!r} + "/d1/hand_regressor.npz").files
    blocks = sorted({{".".join(k.split(".")[1:3]) for k in saved if k.startswith("resnet.layer")}})
    print(json.dumps({{"runs": lines, "max_excess": max(excess), "codes": [first_code, second_code], "blocks": blocks,
                       "resumed_equal": resumed_equal,
                       "losses": [[r["loss"] for r in log] for log in logs],
                       "grad_norms": [[r["grad_norm"] for r in log] for log in logs]}}))
""")


def test_smoke_cli_two_devices_equal_one(embedded_model_path, tmp_path):
    """`train_hand.py --preset smoke --resnet-layers 1,1,1,1 --json --devices N`: the last line is the JSON contract; the
    data-parallel run on 2 (CPU) devices gives the 1-device result; a run stopped by SIGINT resumes to
    the uninterrupted parameters."""
    code = _TWO_DEVICES.format(experiments=str(ROOT / "experiments"), model=str(embedded_model_path),
                               tmp=str(tmp_path))
    # the persistent compilation cache lets the interrupted run's two calls reuse the first run's programs
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_ENABLE_X64": "0",
           "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax_cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900,
                          cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    one, two = result["runs"]["1"], result["runs"]["2"]
    for run in (one, two):
        assert {"steps", "loss_first", "loss_last", "auc_first", "auc_last"} <= run.keys()
        assert run["steps"] == 2 and 0.0 <= run["auc_first"] <= 1.0 and np.isfinite(run["loss_last"])
    assert (one["devices"], two["devices"]) == (1, 2)
    assert one["loss_first"] == pytest.approx(two["loss_first"], rel=1e-5)
    assert one["auc_first"] == two["auc_first"]  # the same initial network, evaluated alike
    np.testing.assert_allclose(*result["losses"], rtol=1e-4)
    # the same program with its reductions split over two devices: float32 rounding only
    np.testing.assert_allclose(*result["grad_norms"], rtol=1e-4)
    assert result["max_excess"] < 1e-3
    # interrupted by SIGINT after step 1 (exit 130, checkpoint saved), resumed: the uninterrupted result
    assert result["codes"] == [130, 0]
    assert result["resumed_equal"]
    assert result["blocks"] == ["layer1.0", "layer2.0", "layer3.0", "layer4.0"]  # --resnet-layers 1,1,1,1
