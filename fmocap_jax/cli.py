"""The `fmocap` command line.

Exit codes: 0 done; 2 bad input or an unwritable output (one line on stderr); 3 (`fmocap run`) the
run finished and wrote its results but an optional output failed (the render: one line on stderr,
recorded in `summary.json`); 130 stopped by Ctrl-C (one line; `fmocap run` keeps its finished
frames for `--resume`).

`fmocap run`, `live`, `view` and `demo` keep JAX's persistent compilation cache (`compile_cache`):
a program compiled by one run is loaded, not compiled, by the next.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

from .errors import FmocapError
from .files.cache_folder import cache_root

COMPILE_CACHE_OFF_ENV = "FMOCAP_NO_COMPILE_CACHE"
"""Set to anything but empty or `0`, it turns the compile cache off as `--no-compile-cache` does."""
CACHE_MIN_COMPILE_S = 0.0
"""`jax_persistent_cache_min_compile_time_secs`: every program is kept, however fast it compiles.
JAX's default (1 s) leaves out the small programs (array conversions, eager operations, 0.04-0.3 s
each on 2 cores), ~30 of the 39 in a photo's run: seconds that every later run would spend compiling
them again, against milliseconds to load each (see README, "Compile cache")."""
CACHE_MIN_ENTRY_BYTES = 0
"""`jax_persistent_cache_min_entry_size_bytes`: no entry is too small to keep (the same reason)."""
_CACHE_OPTIONS = ("jax_enable_compilation_cache", "jax_compilation_cache_dir",
                  "jax_persistent_cache_min_compile_time_secs", "jax_persistent_cache_min_entry_size_bytes")


def compile_cache_folder() -> Path:
    """Where the compile cache lives: the folder JAX is already given (`JAX_COMPILATION_CACHE_DIR`
    or `jax_compilation_cache_dir`), else `xla/` in the project's cache folder (`$FMOCAP_CACHE`,
    else `~/.cache/fmocap_jax`), beside the embedded model."""
    import jax

    given = jax.config.jax_compilation_cache_dir
    return Path(given) if given else cache_root() / "xla"


def _unwritable(folder: Path) -> str | None:
    """Why `folder` cannot hold the cache (it is created if missing), or None where it can."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write_check_"):
            pass
    except OSError as err:
        return err.strerror or type(err).__name__
    return None


@contextlib.contextmanager
def compile_cache(enabled: bool) -> Iterator[Path | None]:
    """JAX's persistent compilation cache on (`compile_cache_folder`) or off for the block, the
    process's previous settings restored after it.

    Off where `enabled` is false, where `FMOCAP_NO_COMPILE_CACHE` is set, or where the folder
    cannot be created or written (one warning; the command goes on uncached). Thresholds:
    `CACHE_MIN_COMPILE_S` and `CACHE_MIN_ENTRY_BYTES`, unless their `JAX_PERSISTENT_CACHE_*`
    environment variables set them. Yields the folder in use, or None (off).
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache as jax_cache

    before = {name: getattr(jax.config, name) for name in _CACHE_OPTIONS}
    folder = None
    if enabled and os.environ.get(COMPILE_CACHE_OFF_ENV, "") in ("", "0"):
        folder = compile_cache_folder()
        problem = _unwritable(folder)
        if problem is not None:
            warnings.warn(f"the compile cache {folder} cannot be written ({problem}): running without it, so "
                          "every program compiles again (--no-compile-cache silences this)", stacklevel=3)
            folder = None
    jax.config.update("jax_enable_compilation_cache", folder is not None)
    if folder is not None:
        jax.config.update("jax_compilation_cache_dir", str(folder))
        for name, value in (("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S),
                            ("jax_persistent_cache_min_entry_size_bytes", CACHE_MIN_ENTRY_BYTES)):
            if name.upper() not in os.environ:
                jax.config.update(name, value)
    jax_cache.reset_cache()  # JAX opens its cache once per process: make it take these settings
    try:
        yield folder
    finally:
        for name, value in before.items():
            jax.config.update(name, value)
        jax_cache.reset_cache()


def _make_model(args: argparse.Namespace) -> None:
    from .body.synthetic import write_synthetic_smplx

    path = write_synthetic_smplx(args.out, seed=args.seed)
    print(f"wrote the embedded synthetic SMPL-X model (seed {args.seed}) to {path}")


def _demo(args: argparse.Namespace) -> None:
    from .pipeline.demo import run_demo

    run_demo(args.out, args.smplx_model, num_frames=args.frames, real_photo=not args.no_real_photo)
    print(f"wrote the clip, three runs' overlay videos, motion, BVH and meshes under {args.out}/")


def _convert_checkpoint(args: argparse.Namespace) -> None:
    from .regressors.frankmocap import load_frankmocap_body, load_frankmocap_hand, save_regressor

    if args.out.suffix != ".npz":
        raise FmocapError(f"--out must name a .npz file, got {args.out}")
    load = load_frankmocap_hand if args.kind == "hand" else load_frankmocap_body
    net = load(args.checkpoint, args.mean_params)
    save_regressor(args.out, net)
    print(f"wrote the {args.kind} regressor converted from {args.checkpoint} to {args.out}")
    if args.kind == "body" and net.unexpected_keys:
        print(f"ignored {len(net.unexpected_keys)} unexpected checkpoint key(s): {', '.join(net.unexpected_keys)}")


def _add_model_arguments(parser: argparse.ArgumentParser, without_weights: str) -> None:
    """The body model and the modules' weights (`fmocap run`, `fmocap live`)."""
    parser.add_argument("--smplx-model", type=Path, default=None,
                        help="SMPL-X .npz/.pkl (default: the embedded synthetic model)")
    parser.add_argument("--body-checkpoint", type=Path, default=None,
                        help=f"FrankMocap's body .pt or our converted .npz (default: {without_weights})")
    parser.add_argument("--hand-checkpoint", type=Path, default=None,
                        help=f"FrankMocap's pose_shape_best.pth or our converted .npz (default: {without_weights})")
    parser.add_argument("--hand-mean", type=Path, default=None, help="mean_mano_params.pkl (for a .pth hand checkpoint)")


def _add_compile_cache_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="compile every program afresh, keeping none (default: kept in $FMOCAP_CACHE/xla, "
                             f"else ~/.cache/fmocap_jax/xla; also {COMPILE_CACHE_OFF_ENV}=1)")


def _live(args: argparse.Namespace) -> int:
    from .viewer.live import main_live

    return main_live(args)


def _view(args: argparse.Namespace) -> int:
    from .viewer.run_view import main_view

    return main_view(args)


def _exports(text: str) -> tuple[str, ...]:
    return tuple(part.strip().lower() for part in text.split(",") if part.strip())


EXIT_OUTPUT_FAILED = 3
"""`fmocap run`: the results are written but an optional output (the render) failed."""
EXIT_INTERRUPTED = 130


def _run(args: argparse.Namespace) -> int:
    from .pipeline.run import RunOptions, run_pipeline

    options = RunOptions(
        mode=args.mode, detector=args.detector, keypoints=args.keypoints, smplx_model=args.smplx_model,
        body_checkpoint=args.body_checkpoint, hand_checkpoint=args.hand_checkpoint, hand_mean=args.hand_mean,
        fast_hand_boxes=args.fast_hand_boxes, smooth=args.smooth, render=args.render, side_view=not args.no_side_view,
        render_keypoints=args.render_keypoints, detection_confidence=args.detection_confidence,
        exports=args.export, max_people=args.max_people, resume=args.resume, chunk=args.chunk,
        extra_joint_regressor=args.extra_joint_regressor, hand_pose_dims=args.hand_pose_dims, progress=not args.quiet)
    report = run_pipeline(args.input, args.out, options)
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in {**report.seconds, **report.output_seconds}.items())
    resumed = f" ({report.frames_resumed} done before, skipped)" if report.frames_resumed else ""
    processed = report.num_frames - report.frames_resumed
    rate = f"{report.frames_per_second:.2f} frames/s"
    if report.steady_frames_per_second != report.frames_per_second:
        rate = f"{report.steady_frames_per_second:.2f} frames/s after the first chunk ({rate} with its compiling)"
    print(f"processed {processed} frames{resumed} at {rate}; stages: {stages}")
    print(f"wrote {len(report.written)} files under {report.out_dir} (see {report.out_dir / 'summary.json'})")
    for problem in report.problems:
        print(f"fmocap: error: {problem} (the other outputs are written; summary.json records it)", file=sys.stderr)
    return EXIT_OUTPUT_FAILED if report.problems else 0


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    clear = "\r\033[K" if sys.stderr.isatty() else ""  # over a terminal's progress line, which is redrawn
    print(f"{clear}fmocap: warning: {message}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fmocap", description="FrankMocap in JAX: whole-body SMPL-X motion capture.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    make = sub.add_parser("make-model", help="write the embedded synthetic SMPL-X-format model (.npz)")
    make.add_argument("--out", type=Path, required=True, help="output .npz path")
    make.add_argument("--seed", type=int, default=0, help="generator seed (default 0, the embedded default)")
    make.set_defaults(func=_make_model)

    demo = sub.add_parser("demo", help="the whole pipeline on a synthetic waving clip, with an accuracy table")
    demo.add_argument("--out", type=Path, default=Path("demo_output"), help="output folder (default demo_output/)")
    demo.add_argument("--smplx-model", type=Path, default=None,
                      help="an SMPL-X .npz/.pkl file (default: the embedded synthetic model)")
    demo.add_argument("--frames", type=int, default=48, help="length of the synthetic clip (default 48)")
    demo.add_argument("--no-real-photo", action="store_true",
                      help="skip the real photo (scikit-image's astronaut through MediaPipe and the fit)")
    _add_compile_cache_argument(demo)
    demo.set_defaults(func=_demo)

    run = sub.add_parser("run", help="motion capture: images or a video in, whole-body SMPL-X motion out")
    run.add_argument("input", type=Path, help="an image, a folder of images, or a video file")
    run.add_argument("--out", type=Path, required=True, help="output folder")
    run.add_argument("--mode", choices=("auto", "copy-paste", "optimize"), default="auto",
                     help="integration: copy-and-paste (eq. 7-8) or the optimisation (eq. 9); default auto: "
                          "copy-paste with FrankMocap's body network (--body-checkpoint), else optimize (MediaPipe's "
                          "landmarks or the mean pose are fitted to the keypoints); the mode run is in summary.json")
    run.add_argument("--detector", choices=("auto", "openpose", "mediapipe", "none"), default="auto",
                     help="where keypoints and boxes come from (default auto: openpose with --keypoints DIR, "
                          "else MediaPipe, which also gives 3D landmarks standing in for missing weights)")
    run.add_argument("--detection-confidence", type=float, default=0.3, metavar="P",
                     help="MediaPipe's person-detection threshold, 0..1 (default 0.3; higher finds fewer people)")
    run.add_argument("--keypoints", type=Path, default=None,
                     help="OpenPose JSON folder (BODY_25 + hands, one *_keypoints.json per frame)")
    _add_model_arguments(run, "untrained: the mean pose / hand, or MediaPipe's 3D landmarks where it detects")
    run.add_argument("--fast-hand-boxes", action="store_true",
                     help="hand boxes from the body module's hand joints (FrankMocap's fast mode)")
    run.add_argument("--smooth", action="store_true", help="smooth each track over time (the paper's kernel)")
    run.add_argument("--render", choices=("mp4", "png"), default=None,
                     help="draw the meshes over the frames (no OpenGL, no display needed)")
    run.add_argument("--no-side-view", action="store_true", help="render without the side-view panel")
    run.add_argument("--render-keypoints", action="store_true",
                     help="with --render: also draw the detected keypoints (dots) and the fitted joints (rings)")
    run.add_argument("--export", type=_exports, default=(), metavar="LIST",
                     help="comma-separated: obj,glb (meshes per frame), bvh (per track), pkl (FrankMocap's layout)")
    run.add_argument("--extra-joint-regressor", type=Path, default=None, metavar="NPY",
                     help="FrankMocap's J_regressor_extra_smplx.npy (9 x vertices) for the pkl's 49 joints "
                          "(default: our approximation from the model's own joint regressor)")
    run.add_argument("--max-people", type=int, default=None, help="at most this many people per frame (largest first)")
    run.add_argument("--resume", action="store_true", help="continue a stopped run in the same --out")
    run.add_argument("--chunk", type=int, default=8, help="frames processed together (default 8)")
    run.add_argument("--hand-pose-dims", type=int, default=6,
                     help="finger coordinates fitted per hand in optimize mode (0..45, default 6)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_compile_cache_argument(run)
    run.set_defaults(func=_run)

    live = sub.add_parser("live", help="live capture from a camera or a stream, shown in the browser")
    live.add_argument("--camera", required=True, metavar="INDEX_OR_PATH",
                      help="an OpenCV camera index (0, 1, ...) or a video file / stream URL (played at its own "
                           "frame rate as a stand-in camera)")
    live.add_argument("--port", type=int, default=8080, help="the page's port (default 8080; the next free one if taken)")
    live.add_argument("--mode", choices=("auto", "copy-paste", "optimize"), default="auto",
                      help="integration per frame; default auto: copy-paste with FrankMocap's body network, else "
                           "optimize (each followed person warm-started; costlier per frame than copy-paste)")
    live.add_argument("--record", type=Path, default=None, metavar="DIR",
                      help="also write a run folder as `fmocap run` does (records, tracks, BVH, summary.json)")
    live.add_argument("--detection-confidence", type=float, default=0.3, metavar="P",
                      help="MediaPipe's person-detection threshold, 0..1 (default 0.3)")
    live.add_argument("--max-people", type=int, default=None, help="at most this many people per frame")
    live.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N processed frames")
    _add_model_arguments(live, "MediaPipe's 3D landmarks")
    _add_compile_cache_argument(live)
    live.set_defaults(func=_live)

    view = sub.add_parser("view", help="a finished run (fmocap run or live --record) in the browser, in 3D over time")
    view.add_argument("run_dir", type=Path, metavar="DIR", help="the run folder (the --out of fmocap run)")
    view.add_argument("--port", type=int, default=8080, help="the page's port (default 8080; the next free one if taken)")
    view.add_argument("--smplx-model", type=Path, default=None,
                      help="the SMPL-X model the run used (default: the embedded synthetic model)")
    _add_compile_cache_argument(view)
    view.set_defaults(func=_view)

    convert = sub.add_parser("convert-checkpoint",
                             help="convert FrankMocap's released hand or body network to our .npz")
    convert.add_argument("kind", choices=("hand", "body"), help="which network the checkpoint holds")
    convert.add_argument("checkpoint", type=Path,
                         help="pose_shape_best.pth (hand) or the SPIN-style body .pt (weights under 'model')")
    convert.add_argument("--mean-params", type=Path, default=None,
                         help="mean_mano_params.pkl (hand, required) or smpl_mean_params.npz (body, used "
                              "when the checkpoint lacks the init_* buffers)")
    convert.add_argument("--out", type=Path, required=True, help="output .npz path")
    convert.set_defaults(func=_convert_checkpoint)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax
    # The command owns its process: run computations on the calling thread, which on small CPU
    # machines saves 0.1 ms of thread hand-over per call (see README, "Speed").
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    try:
        with warnings.catch_warnings():  # a skipped frame or file: one line, like the errors
            warnings.showwarning = _show_warning
            caching = (compile_cache(not args.no_compile_cache) if hasattr(args, "no_compile_cache")
                       else contextlib.nullcontext())
            with caching:
                code = args.func(args)
    except (FmocapError, OSError) as err:  # bad input or an unwritable output: one line
        print(f"fmocap: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = ""
        if args.command == "run":
            hint = (f": the finished frames are kept in {args.out / 'frames'}; the same command with --resume "
                    "continues")
        print(f"fmocap: interrupted{hint}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
