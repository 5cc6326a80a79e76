"""Milliseconds per person: MediaPipe landmarks -> body and hand predictions, one jitted call a person
against one batched call for all of them.

Command:   .venv/bin/python experiments/bench_mediapipe_regressors.py [--people 8] [--rounds 5] [--reps 50]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU).
Runtime:   about 10-20 s (compiling four small programs, then timing).

The functions are `regressors.mediapipe.body_prediction_from_world_landmarks` and
`hand_params_from_world_landmarks` (what the pipeline calls per person), single (one call a person)
and batched (`jax.vmap` over the people, one call). Inputs: the embedded model's rest-pose joints as
world landmarks (hip-centred pose, centred hands) plus 1 cm Gaussian noise per person; the cost does
not depend on the values. The two variants take turns, round by round, so background load hits both
alike; each figure is the median over rounds of the mean of `reps` calls, and the ratio is single /
batched per person (how much a per-person loop costs over one batch).

The test suite checks that each function compiles once for any number of people
(`tests/test_mediapipe_regressors.py`); the per-call cost, a matter of the machine's load, is here.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _timing import time_calls  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--people", type=int, default=8)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--reps", type=int, default=50)
    args = p.parse_args(argv)
    if args.people < 1 or args.rounds < 1 or args.reps < 1:
        print("bench_mediapipe_regressors.py: --people, --rounds and --reps must be positive", file=sys.stderr)
        return 2

    import jax
    import jax.numpy as jnp
    import numpy as np

    from fmocap_jax.body import skeleton
    from fmocap_jax.body.body_model import SmplxParams, load_smplx, smplx_joints
    from fmocap_jax.body.synthetic import default_model_path
    from fmocap_jax.integration.keypoints import MEDIAPIPE_HOLISTIC
    from fmocap_jax.regressors import mediapipe as mp

    model = load_smplx(default_model_path())
    rest = np.asarray(smplx_joints(model, SmplxParams.zeros(model)), np.float64)
    rng = np.random.default_rng(0)
    n = args.people
    # each pose landmark at its model keypoint (the pelvis where the table has none: the cost is the same)
    pose_ids = np.array([0 if j is None else j for j in MEDIAPIPE_HOLISTIC.joint_ids[:33]])
    pose = rest[pose_ids][None] + rng.normal(0.0, 0.01, (n, 33, 3))
    pose -= 0.5 * (pose[:, 23:24] + pose[:, 24:25])
    hand_ids = np.asarray(skeleton.LEFT_HAND_OPENPOSE_JOINTS)
    hand = rest[hand_ids][None] + rng.normal(0.0, 0.01, (n, 21, 3))
    hand -= hand.mean(axis=1, keepdims=True)
    pose, hand = jnp.asarray(pose, jnp.float32), jnp.asarray(hand, jnp.float32)
    visibility = jnp.ones((n, 33), jnp.float32)

    body_one = mp.body_prediction_from_world_landmarks
    hand_one = functools.partial(mp.hand_params_from_world_landmarks, side="left")
    body_many = jax.jit(jax.vmap(body_one, in_axes=(None, 0, 0)))
    hand_many = jax.jit(jax.vmap(hand_one, in_axes=(None, 0)))
    calls = {
        "body single": lambda: [jax.block_until_ready(body_one(model, pose[i], visibility[i])) for i in range(n)],
        "body batched": lambda: jax.block_until_ready(body_many(model, pose, visibility)),
        "hand single": lambda: [jax.block_until_ready(hand_one(model, hand[i])) for i in range(n)],
        "hand batched": lambda: jax.block_until_ready(hand_many(model, hand)),
    }
    for fn in calls.values():
        fn()  # compile
    times: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(args.rounds):
        for key, fn in calls.items():
            times[key].append(time_calls(fn, args.reps) / n * 1e3)
    median = {k: statistics.median(v) for k, v in times.items()}
    print(f"{n} people, median of {args.rounds} rounds of {args.reps} calls, ms per person "
          f"(load average {os.getloadavg()[0]:.1f})")
    for part in ("body", "hand"):
        single, batched = median[f"{part} single"], median[f"{part} batched"]
        print(f"{part}: single {single:.3f}, batched {batched:.3f}, ratio single/batched {single / batched:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
