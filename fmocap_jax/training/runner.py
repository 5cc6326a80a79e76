"""One resumable training run in a folder: the loop around `loop.make_train_step`.

    run_dir/config.json        the configuration, with its fingerprint (a resume must match it)
    run_dir/checkpoint.npz     the latest `TrainState` + data order (`checkpoints.py`), replaced atomically
    run_dir/train_log.jsonl    a record every `log_every` steps (loss, terms, grad norm, step/s, skipped)
    run_dir/eval.csv           a row per evaluation and held-out set
    run_dir/results.json       the run's summary (first/last loss, every evaluation, speed)

`run_training` resumes from `checkpoint.npz` when there is one (logs truncated to its step), saves one
every `checkpoint_every` steps, at the end, and when interrupted (Ctrl-C / SIGTERM: the current step
finishes, a checkpoint is written, the function returns), so an interrupted run loses at most the
step in flight and a resumed run reaches the parameters an uninterrupted one reaches. The next batch
is prepared on a worker thread while the step runs. A non-finite loss stops the run with the state
saved beside the last good checkpoint (`checkpoint_nonfinite.npz`).
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..files.atomic_files import atomic_write_json
from ..errors import TrainingStateError
from .checkpoints import config_fingerprint, load_checkpoint, save_checkpoint
from .loop import OptimizerConfig, init_train_state, make_mesh, make_optimizer, make_train_step, replicate, shard_batch
from .run_log import CsvLog, JsonlLog, ProgressBar
from .streams import DataOrder, MixedStream

__all__ = ["RunConfig", "Schedule", "run_training"]


@dataclasses.dataclass(frozen=True)
class Schedule:
    """How long a run is and how often it logs, evaluates and checkpoints (in steps)."""

    steps: int
    batch_size: int
    log_every: int = 10
    eval_every: int = 1000
    checkpoint_every: int = 500


def _jsonable(value):
    if hasattr(value, "_asdict"):  # NamedTuples (loss weights): by field name
        return {k: _jsonable(v) for k, v in value._asdict().items()}
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What every training run has (the hand and body recipes' configurations extend it)."""

    name: str
    datasets: tuple[tuple[str, float], ...]
    """`(dataset name, sampling weight)` pairs."""
    eval_datasets: tuple[str, ...] = ()
    """Held-out sets, `"name:split"`, evaluated at step 0, every `eval_every` steps and at the end."""
    image_size: int = 224
    batch_size: int = 64
    steps: int = 100_000
    learning_rate: float = 1e-4
    clip_norm: float | None = None
    """Global-norm gradient clipping; None: off."""
    seed: int = 0
    """Network initialisation and data order."""
    log_every: int = 10
    eval_every: int = 1000
    checkpoint_every: int = 500
    eval_samples: int | None = None
    """Evaluate on at most this many samples per set (None: all)."""
    synthetic_samples: int = 4096
    """Size of a synthetic training set."""
    resnet_layers: tuple[int, ...] = (3, 4, 6, 3)
    """Bottlenecks per stage of a freshly initialised network's trunk: ResNet-50's by default; a
    shallower trunk (e.g. (1, 1, 1, 1), `regressors.resnet.init_resnet50`) for quick runs of the machinery."""

    def to_json(self) -> dict:
        """Every field, JSON-able (tuples as lists, loss weights as dicts)."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def training_fingerprint(self) -> str:
        """What a resume must match: every field that changes the trained parameters."""
        d = self.to_json()
        for k in ("name", "log_every", "eval_every", "eval_samples", "eval_datasets", "checkpoint_every"):
            d.pop(k)
        return config_fingerprint(d)

    def schedule(self) -> Schedule:
        return Schedule(self.steps, self.batch_size, self.log_every, self.eval_every, self.checkpoint_every)

    def optimizer_config(self) -> OptimizerConfig:
        return OptimizerConfig(learning_rate=self.learning_rate, clip_norm=self.clip_norm)


class _Interrupt:
    """SIGINT / SIGTERM set a flag; the loop saves a checkpoint and stops after the current step."""

    def __init__(self):
        self.requested = False
        self._old: dict = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handler, Ctrl-C raises as usual
                pass
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def run_training(
    run_dir: str | Path, *, config_json: dict, fingerprint: str, params: Any, optimizer_config: OptimizerConfig,
    loss_fn: Callable[[Any, Any], tuple[jax.Array, tuple[dict, dict]]], stream: MixedStream, schedule: Schedule,
    evaluate: Callable[[Any], list[dict]] | None = None, eval_fields: list[str] | None = None,
    finish: Callable[[Path, Any], None] | None = None, num_devices: int | None = None,
    stop_after: int | None = None, progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) a training run in `run_dir`.

    Args:
        run_dir: the run's folder (created).
        config_json: the configuration, written to `config.json`.
        fingerprint: what a resume must match (`checkpoints.config_fingerprint` of the settings that
            change the trained parameters).
        params: the initial network (ignored when resuming).
        optimizer_config: Adam, clipping, BN momentum.
        loss_fn: `(params, batch) -> (loss, (terms, batch_stats))`.
        stream: the data order (`streams.MixedStream`).
        schedule: steps, batch size, intervals.
        evaluate: `params -> rows` (one dict per held-out set, each with a `"dataset"`), run at step 0,
            every `eval_every` steps and at the end.
        eval_fields: the columns of `eval.csv`.
        finish: `(run_dir, params)`, called once the last step is done (e.g. save the network).
        num_devices: data-parallel devices (a `"data"` mesh); None: the default device, no mesh.
        stop_after: stop (with a checkpoint) after this many steps in this call, as an interruption
            would; None: run to `schedule.steps`.
        progress: draw the progress bar on stderr.

    Returns:
        The summary written to `results.json`: `loss_first` is the first step's loss (the initial
        network's), `loss_last` the mean over the last `log_every` steps (one batch's loss is noisy).

    Raises:
        TrainingStateError: the folder holds a checkpoint of another configuration, a corrupt one, or logs
            without a checkpoint.
        FloatingPointError: the loss became non-finite.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(run_dir / "config.json", {**config_json, "fingerprint": fingerprint})
    optimizer = make_optimizer(params, optimizer_config)
    state = init_train_state(params, optimizer)
    order = stream.start()
    ckpt = run_dir / "checkpoint.npz"
    log = JsonlLog(run_dir / "train_log.jsonl")
    evals = CsvLog(run_dir / "eval.csv", ["step", *(eval_fields or ["dataset"])])
    history: dict[str, Any] = {"loss_first": None, "recent_losses": [], "evals": []}
    if ckpt.exists():
        state, meta = load_checkpoint(ckpt, state, fingerprint=fingerprint)
        order = DataOrder.from_json(meta["data_order"])
        history = meta["extra"].get("history", history)
        log.truncate_after(int(state.step))
        evals.truncate_after(int(state.step))
    elif log.path.exists() or evals.path.exists():
        raise TrainingStateError(f"{run_dir}: holds logs of a run but no checkpoint.npz; use a new folder")

    mesh = None if num_devices is None else make_mesh(num_devices)
    if mesh is not None and schedule.batch_size % mesh.devices.size:
        raise ValueError(f"batch size {schedule.batch_size} is not a multiple of {mesh.devices.size} devices")
    state = replicate(jax.tree.map(jnp.asarray, state), mesh)
    step_fn = make_train_step(loss_fn, optimizer, optimizer_config, mesh)

    def run_evaluation(step: int) -> None:
        if evaluate is None:
            return
        for row in evaluate(state.params):
            row = {"step": step, **row}
            evals.append(row)
            history["evals"].append({k: row.get(k) for k in evals.fieldnames})

    start = int(state.step)
    if start == 0 and not history["evals"]:
        run_evaluation(0)
    end = schedule.steps if stop_after is None else min(schedule.steps, start + stop_after)
    bar = ProgressBar(schedule.steps, start, enabled=progress)
    t_start, timed_from = time.perf_counter(), None
    pool = ThreadPoolExecutor(1)
    pending = pool.submit(stream.next_batch, order, schedule.batch_size) if start < end else None
    step = start
    try:
        with _Interrupt() as interrupt:
            while step < end:
                batch, order = pending.result()
                if step + 1 < end:
                    pending = pool.submit(stream.next_batch, order, schedule.batch_size)
                state, metrics = step_fn(state, shard_batch(batch, mesh))
                step += 1
                loss = float(metrics["loss"])
                if timed_from is None:
                    timed_from = (time.perf_counter(), step)  # after the first step: compilation excluded
                if not np.isfinite(loss):
                    save_checkpoint(run_dir / "checkpoint_nonfinite.npz", state, fingerprint=fingerprint,
                                    data_order=order.to_json())
                    raise FloatingPointError(f"step {step}: the loss is {loss}; the state is saved in "
                                             f"{run_dir / 'checkpoint_nonfinite.npz'}")
                if history["loss_first"] is None:
                    history["loss_first"] = loss
                history["recent_losses"] = (history["recent_losses"] + [loss])[-schedule.log_every:]
                if step % schedule.log_every == 0 or step == end:
                    log.append({"step": step, **{k: float(v) for k, v in metrics.items()},
                                "steps_per_s": bar.rate(step), "skipped": order.skipped})
                bar.update(step, loss)
                if step % schedule.eval_every == 0 and step < schedule.steps:
                    run_evaluation(step)
                if step % schedule.checkpoint_every == 0 or step == end or interrupt.requested:
                    save_checkpoint(ckpt, state, fingerprint=fingerprint, data_order=order.to_json(),
                                    extra={"history": history})
                if interrupt.requested:
                    print(f"fmocap_jax: interrupted at step {step}; checkpoint saved, run again to resume",
                          file=sys.stderr)
                    break
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    finished = step >= schedule.steps
    if finished:
        if evaluate is not None and (not history["evals"] or history["evals"][-1]["step"] != step):
            run_evaluation(step)
            save_checkpoint(ckpt, state, fingerprint=fingerprint, data_order=order.to_json(),
                            extra={"history": history})
        if finish is not None:
            finish(run_dir, jax.device_get(state.params))
    steady = None
    if timed_from is not None and step > timed_from[1]:
        steady = (step - timed_from[1]) / (time.perf_counter() - timed_from[0])
    recent = history["recent_losses"]
    summary = {"steps": step, "finished": finished, "loss_first": history["loss_first"],
               "loss_last": float(np.mean(recent)) if recent else None, "evals": history["evals"], "steps_per_s": steady,
               "wall_s": time.perf_counter() - t_start, "devices": 1 if mesh is None else int(mesh.devices.size)}
    atomic_write_json(run_dir / "results.json", summary)
    return summary
