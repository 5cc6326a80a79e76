"""Benchmark of the integration module on the recovery setting.

A synthetic clip (`fmocap_jax.synthetic_clip`: plausible whole-body poses of the embedded model,
2 px keypoint noise, regressor-like errors of ~15 degrees per joint and 30 degrees at the wrists),
integrated by copy-and-paste and by the optimisation (optimistix Levenberg-Marquardt, 20 steps,
vmapped over the clip's frames). Prints a table and, as its last line, one JSON object with
`frames, lm_steps, fps_copy_paste, fps_optimize, reproj_px_init, reproj_px_final, wrist_deg_init,
wrist_deg_final` (init: copy-and-paste without Γ, the optimisation's start).

Goals on a 2-core CPU: optimisation >= 200 frames/s, copy-and-paste >= 100,000 frames/s. There is
no reference implementation to run beside it (FrankMocap never released its optimisation; the
paper's ran at 1.1 frames/s on a GPU). What it does run beside it is the solver's own floor: the
same `optimistix.LevenbergMarquardt` + `lineax.Normal(Cholesky)`, the same variable and residual
counts, steps and frames, on a residual that costs next to nothing (`tanh(A z) - b`: nonlinear,
so that XLA cannot hoist the Jacobian and its factorisation out of the loop), and 20 bare damped
Gauss-Newton steps on it in plain JAX; the table prints the fit's share of the floor
(`fps_lm_floor`, `fps_dense_gn_bound` in the JSON). Each timing is the median of `--rounds` calls
after a warm-up (compile) call.

Results (this 2-core machine, load average ~1.4, 256 frames; ranges over runs):
  hand_pose_dims 6 (default, 91 variables, 262 residuals): copy-and-paste 145-230k frames/s;
    optimisation 46-51 frames/s; LM floor 91-109; dense GN bound 206-212; reprojection 35.2 -> 2.40 px,
    wrist 45.0 -> 4.57 deg (copy-and-paste with Γ 5.00).
  hand_pose_dims 0 (79, 250): optimisation 58-62, floor 145-163, bound 283; 2.49 px, 4.43 deg.
  hand_pose_dims 45 (169, 340): optimisation 27; 2.16 px, 4.46 deg (floor 35, measured with a linear
    residual, which XLA partly hoists out of the loop: an upper bound).
  Before the fit's Jacobian was formed in closed form (autodiff pushing 91 tangents through the
  residuals): 19 frames/s at the same accuracy. The 200 frames/s goal is above the floor of the
  solver the design prescribes, so no residual function can meet it on this CPU.

    python experiments/bench_integration.py [--frames 256] [--hand-pose-dims 6] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import start_jax  # noqa: E402


def _median_seconds(fn, rounds: int) -> float:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _solver_floor(jax, model, config, prior, init, observation):
    """The same solver on a residual that costs next to nothing, `tanh(A z) - b` (nonlinear: with a
    linear one XLA hoists the constant Jacobian and its factorisation out of the loop), 20 steps.

    What optimistix's Levenberg-Marquardt with `lineax.Normal(Cholesky)` costs by itself here
    (linearising, materialising the damped system, the normal equations, Cholesky, the trust-region
    bookkeeping, vmapped over the same frames): no residual function can make the fit faster. And a
    bound below any solver of this kind: 20 bare damped Gauss-Newton steps in plain JAX (materialise
    J, J^T J + I, Cholesky, solve), without optimistix's trust region.
    """
    import jax.numpy as jnp
    import lineax as lx
    import optimistix as optx

    from fmocap_jax.integration import optimize

    def sizes(prior, init, observation):  # the fit's flattened variables and residuals of one frame
        dims = config.hand_pose_dims
        bases = jnp.zeros((2, dims, 45), init.params.betas.dtype)
        problem = optimize._Problem(model, config.weights, init, prior, observation, bases,
                                    optimize.wrist_global_rotmats(prior.params))
        y = optimize.FitVariables(init.params.global_orient, init.params.body_pose, jnp.zeros(dims), jnp.zeros(dims),
                                  init.params.betas, init.camera)
        return optimize._residuals_and_jacobian(y, problem, config)[1]

    one = jax.tree.map(lambda x: x[0], (prior, init, observation))
    m, n = jax.eval_shape(sizes, *one).shape
    frames = observation.points.shape[0]
    a = jax.random.normal(jax.random.PRNGKey(1), (frames, m, n)) / n
    b = jax.random.normal(jax.random.PRNGKey(2), (frames, m))
    solver = optx.LevenbergMarquardt(rtol=0.0, atol=0.0, linear_solver=lx.Normal(lx.Cholesky()))

    def solve(a, b):
        fn = lambda z, ab: jnp.tanh(ab[0] @ z) - ab[1]  # noqa: E731
        return optx.least_squares(fn, solver, jnp.zeros(n), args=(a, b), max_steps=config.num_steps,
                                  throw=False).value

    def dense_gauss_newton(a, b):  # no trust region, no bookkeeping: 20 plain damped GN steps
        def step(z, _):
            r, linear = jax.linearize(lambda z: jnp.tanh(a @ z) - b, z)
            jac = jax.vmap(linear, out_axes=1)(jnp.eye(n))
            chol = jnp.linalg.cholesky(jac.T @ jac + jnp.eye(n))
            return z - jax.scipy.linalg.cho_solve((chol, True), jac.T @ r), None
        return jax.lax.scan(step, jnp.zeros(n), None, length=config.num_steps)[0]

    return jax.jit(jax.vmap(solve)), jax.jit(jax.vmap(dense_gauss_newton)), (a, b), (n, m)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--hand-pose-dims", type=int, default=6, help="finger coordinates fitted per hand")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    jax = start_jax(sync_dispatch=True)
    import numpy as np

    import fmocap_jax as fj
    from fmocap_jax.integration import FitConfig, copy_and_paste, fit_whole_body_frames, wrist_global_error_deg

    model = fj.load_smplx()
    clip = fj.synthetic_clip(model, jax.random.PRNGKey(args.seed), args.frames)

    paste = jax.jit(lambda clip, convert: jax.vmap(
        lambda b, l, r, h: copy_and_paste(model, b, l, r, h, convert_wrists=convert))(
        clip.body, clip.left_hand, clip.right_hand, clip.hands_present), static_argnums=1)
    config = FitConfig(hand_pose_dims=args.hand_pose_dims)
    prior = jax.block_until_ready(paste(clip, True))
    init = jax.block_until_ready(paste(clip, False))

    start = time.perf_counter()
    result = jax.block_until_ready(fit_whole_body_frames(model, config, prior, init, clip.observation))
    compile_s = time.perf_counter() - start
    t_paste = _median_seconds(lambda: jax.block_until_ready(paste(clip, True)), max(args.rounds, 20))
    t_fit = _median_seconds(
        lambda: jax.block_until_ready(fit_whole_body_frames(model, config, prior, init, clip.observation)),
        args.rounds)

    floor_fit, floor_gn, floor_args, (n, m) = _solver_floor(jax, model, config, prior, init, clip.observation)
    for solve in (floor_fit, floor_gn):
        jax.block_until_ready(solve(*floor_args))  # compile
    t_floor = _median_seconds(lambda: jax.block_until_ready(floor_fit(*floor_args)), args.rounds)
    t_gn = _median_seconds(lambda: jax.block_until_ready(floor_gn(*floor_args)), args.rounds)

    wrist = jax.jit(jax.vmap(wrist_global_error_deg))
    summary = {
        "frames": args.frames,
        "lm_steps": int(np.max(np.asarray(result.num_steps))),
        "fps_copy_paste": round(args.frames / t_paste, 1),
        "fps_optimize": round(args.frames / t_fit, 2),
        "reproj_px_init": round(float(np.mean(result.reproj_px_init)), 3),
        "reproj_px_final": round(float(np.mean(result.reproj_px_final)), 3),
        "wrist_deg_init": round(float(np.mean(wrist(init.params, clip.truth.params))), 3),
        "wrist_deg_final": round(float(np.mean(wrist(result.whole_body.params, clip.truth.params))), 3),
        "fps_lm_floor": round(args.frames / t_floor, 2),
        "fps_dense_gn_bound": round(args.frames / t_gn, 2),
    }
    copy_paste_wrist = float(np.mean(wrist(prior.params, clip.truth.params)))
    print(f"jax {jax.__version__}, {args.frames} frames, hand_pose_dims={args.hand_pose_dims}, "
          f"first fit call (compile + run) {compile_s:.1f} s")
    print(f"{'':24s}{'ms / clip':>12s}{'frames/s':>12s}{'goal':>10s}")
    print(f"{'copy-and-paste':24s}{t_paste * 1e3:12.2f}{args.frames / t_paste:12.0f}{100000:10d}")
    print(f"{'optimisation (20 LM)':24s}{t_fit * 1e3:12.1f}{args.frames / t_fit:12.1f}{200:10d}")
    print(f"{'LM floor (see above)':24s}{t_floor * 1e3:12.1f}{args.frames / t_floor:12.1f}"
          f"   ({n} variables, {m} residuals; the fit runs at {t_floor / t_fit:.0%} of it)")
    print(f"{'dense GN bound':24s}{t_gn * 1e3:12.1f}{args.frames / t_gn:12.1f}"
          "   (20 plain Gauss-Newton steps, same sizes, zero-cost residual, no optimistix)")
    print(f"reprojection (px, mean): init {summary['reproj_px_init']:.2f} -> final {summary['reproj_px_final']:.2f}")
    print(f"wrist error (deg, mean): init {summary['wrist_deg_init']:.2f}, copy-and-paste {copy_paste_wrist:.2f}, "
          f"final {summary['wrist_deg_final']:.2f}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
