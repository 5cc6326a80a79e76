"""Shared timing harness for the JAX-vs-torch CPU benchmarks (`bench_body_model.py`, `bench_resnet.py`,
`bench_regressors.py`).

torch runs in a worker process of its own that holds nothing but torch (torch's CPU speed was seen to
suffer in processes that also run XLA). The benchmark script re-runs itself with `--torch-worker`;
the worker builds its models and answers timing requests on a line protocol, `<key> <reps>` ->
mean seconds per call (JSON). The two processes take turns, so background load hits both alike.

Also here: setting `XLA_FLAGS` / synchronous CPU dispatch before JAX starts, and the result tables
(median and minimum over rounds, ratio = baseline time / variant time).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence


def time_calls(fn: Callable[[], object], reps: int) -> float:
    """Mean seconds per call over `reps` calls (`fn` must block until its result is ready)."""
    start = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - start) / reps


def serve(calls: Mapping[str, Callable[[], object]], info: Mapping | None = None) -> None:
    """Worker side: warm every call up, announce readiness (with `info`), then answer requests."""
    for fn in calls.values():
        fn()
    print(json.dumps({"ready": True, **(info or {})}), flush=True)
    for line in sys.stdin:
        key, reps = line.split()
        print(json.dumps({"t": time_calls(calls[key], int(reps))}), flush=True)


class Worker:
    """Main side: the torch worker process (`script --torch-worker [extra...]`)."""

    def __init__(self, script: str, *extra: str):
        self.proc = subprocess.Popen([sys.executable, os.path.abspath(script), "--torch-worker", *extra],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = json.loads(self.proc.stdout.readline())
        assert self.info.pop("ready")

    def time(self, key: str, reps: int) -> float:
        self.proc.stdin.write(f"{key} {reps}\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())["t"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def start_jax(xla_flags: str = "", sync_dispatch: bool = False):
    """Import JAX with extra `XLA_FLAGS` and, optionally, synchronous CPU dispatch.

    Both only take effect before JAX's CPU client starts, so call this before anything imports jax.
    """
    if xla_flags:
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {xla_flags}".strip()
    import jax

    if sync_dispatch:
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    return jax


def add_jax_args(parser) -> None:
    parser.add_argument("--xla-flags", default="",
                        help="appended to XLA_FLAGS before JAX starts, e.g. '--xla_cpu_use_onednn=true'")
    parser.add_argument("--sync-dispatch", action="store_true",
                        help="jax_cpu_enable_async_dispatch=False (set before JAX starts)")
    parser.add_argument("--torch-worker", nargs="*", help="(internal) run as the torch worker")


def print_tables(results: Mapping[tuple[str, int], Sequence[float]], batches: Iterable[int],
                 baseline: Callable[[str], str] = lambda name: "torch") -> None:
    """Median and best round per (name, batch): ms per call, items/s and `baseline time / time`.

    `baseline(name)` names the row each row is compared with (default: "torch").
    """
    batches = list(batches)
    names = list(dict.fromkeys(n for n, _ in results))
    width = max(20, *(len(n) + 2 for n in names))
    for label, stat in (("median over rounds", statistics.median), ("best round (minimum)", min)):
        print(f"\n{label}:\n{'variant':{width}s}"
              + "".join(f"  batch {b}: ms/call  img/s  vs torch" for b in batches))
        for name in names:
            row = f"{name:{width}s}"
            for b in batches:
                t = stat(results[(name, b)])
                tt = stat(results[(baseline(name), b)])
                row += f"  {1e3 * t:15.1f} {b / t:6.1f} {tt / t:8.2f}x"
            print(row)
