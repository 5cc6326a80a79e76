"""`fmocap live`: a camera (or a video / stream standing in for one) captured, fitted and shown live
in the browser.

Three threads, each holding at most one frame (latency first: the newest frame is always the one
worked on, an older one waiting is dropped and counted, nothing queues):

    capture (`capture.NewestFrame`)  ->  detect (MediaPipe in video mode, following people from
    one processed frame to the next)  ->  this thread: regress, integrate (copy-and-paste, or the
    optimisation warm-started from each followed person's previous fit), write the frame's record
    (`run._process_chunk` on a one-frame chunk: the same record `fmocap run` writes), the people's
    image-frame vertices from it, the meshes drawn over the frame (`overlay.overlay_frame`), and
    everything pushed to the page.

Detection of the next frame overlaps the rest of this one (MediaPipe releases the GIL), as in
`fmocap run` (`pipeline/ahead.py`). The page (viser, `server.py`) shows the overlay image (JPEG) and
a status line (frame counter, the source's and the processed frame rates, latency median / p95 from
capture to sent, frames dropped) in its panel, and the bodies and hands in its 3D scene
(`scene.PeopleLayer`, orbitable, first seen from where the camera was).

`--record DIR`: the records go into DIR (numbered by processed frame; each record's name carries the
captured frame's number) and at the end `exports.finalize_run` writes the tracks, BVH and
`summary.json` as `fmocap run` does. Without it the records go to a temporary folder, each removed
once shown. The end: `--max-frames`, a file played to its end, Ctrl-C (caught: finalised, exit 0),
or a camera / stream lost mid-run (warned, finalised, exit 0).
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from ..errors import FmocapError

__all__ = ["LiveStats", "LiveLoop", "main_live", "status_line"]

JPEG_QUALITY = 80
LIVE_EXPORTS = ("bvh",)
"""What `--record` exports besides the per-track motion (the issue: records, tracks, BVH, summary)."""


@dataclasses.dataclass
class LiveStats:
    """What a live run did."""

    processed: int = 0
    captured: int = 0
    dropped: int = 0
    """Frames captured but never processed (replaced while waiting, at capture or after detection)."""
    latencies_s: list = dataclasses.field(default_factory=list)
    """Per processed frame: capture to its result sent to the page."""
    sent_at: list = dataclasses.field(default_factory=list)
    """Per processed frame: `time.perf_counter()` when it was sent."""
    source_fps: float | None = None
    ended: str = "max-frames"
    """Why it stopped: `max-frames`, `end of file`, `lost`, `interrupted`."""
    people: int = 0

    def fps(self, skip: int = 1) -> float:
        """Frames processed per second, after the first `skip` (the first compiles the programs)."""
        times = self.sent_at[skip:] if len(self.sent_at) > skip + 1 else self.sent_at
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0

    def latency_ms(self, q: float, skip: int = 1) -> float:
        values = self.latencies_s[skip:] if len(self.latencies_s) > skip else self.latencies_s
        return float(np.percentile(values, q) * 1000.0) if values else float("nan")


def status_line(stats: LiveStats, fps_window: float) -> str:
    """The page's status line."""
    lat = stats.latencies_s[-30:]
    median = np.median(lat) * 1000 if lat else float("nan")
    p95 = np.percentile(lat, 95) * 1000 if lat else float("nan")
    source = f"{stats.source_fps:.0f}" if stats.source_fps else "?"
    return (f"**frame {stats.processed}** · {fps_window:.1f} frames/s (source {source}) · "
            f"latency {median:.0f} ms (p95 {p95:.0f}) · dropped {stats.dropped} · people {stats.people}")


class _Slot:
    """A one-slot buffer: `put` replaces what was not taken (counted in `dropped`)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item = None
        self._full = False
        self.dropped = 0
        self.closed = False

    def put(self, item) -> None:
        with self._cond:
            if self._full:
                self.dropped += 1
            self._item, self._full = item, True
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def take(self, timeout: float = 0.5):
        """`(True, item)`, or `(False, None)` when closed and empty or after `timeout`."""
        with self._cond:
            if not self._full and not self.closed:
                self._cond.wait(timeout)
            if self._full:
                item, self._item, self._full = self._item, None, False
                return True, item
            return False, None


class LiveLoop:
    """The live pipeline over an open `capture.NewestFrame` (module docstring).

    Args:
      capture: the source.
      options: a `run.RunOptions` (mode, detector `mediapipe`, checkpoints, thresholds, max_people).
      server: a viser server to push to (None: nothing shown, e.g. a test).
      record: the run folder (None: records in a temporary folder, removed as shown).
      model: the body model (default: loaded from `options.smplx_model`).
    """

    def __init__(self, capture, options, *, server=None, record: Path | None = None, model=None):
        from ..body.body_model import load_smplx
        from ..integration.keypoints import MEDIAPIPE_HOLISTIC
        from ..integration.optimize import FitConfig
        from ..pipeline.integrate import fit_weights, robust_schedule
        from ..pipeline.mediapipe_detector import MediaPipeDetector
        from ..pipeline.run import _load_regressors, module_sources, LANDMARK_NOTE, UNTRAINED_NOTE

        self.capture = capture
        self.options = options
        self.server = server
        self.model = load_smplx(options.smplx_model) if model is None else model
        self.regressors = _Remembering(_load_regressors(options, self.model))
        self.keypoint_set = MEDIAPIPE_HOLISTIC
        self.sources = module_sources(self.regressors.inner)
        self.notes = []
        for what, key, mean in (("body regressor", "body", "mean_pose"), ("hand regressor", "hands", "mean_hand")):
            if self.sources[key] == mean:
                self.notes.append(UNTRAINED_NOTE.format(what=what))
            elif self.sources[key] == "mediapipe_landmarks":
                self.notes.append(LANDMARK_NOTE.format(what=what))
        self.mode = options.mode
        if self.mode == "copy-paste" and self.sources["body"] == "mean_pose":
            self.mode = "optimize"
            self.notes.append("--mode copy-paste without body weights would paste the mean pose: fitting instead "
                              "(optimize)")
        self.config = FitConfig(weights=fit_weights(self.sources["body"], self.sources["hands"]),
                                keypoints=self.keypoint_set, hand_pose_dims=options.hand_pose_dims,
                                robust_schedule=robust_schedule(self.sources["body"]))
        self.detector = MediaPipeDetector(static_image_mode=False, max_people=options.max_people,
                                          min_detection_confidence=options.detection_confidence)
        self.record = None if record is None else Path(record)
        self.out = self.record or Path(tempfile.mkdtemp(prefix="fmocap_live_"))
        self.stats = LiveStats(source_fps=capture.fps if capture.paced else capture.source_fps)
        self.write_times: dict[int, float] = {}
        self.seconds = dict.fromkeys(("decode", "detect", "regress", "integrate", "write", "vertices", "show"), 0.0)
        self._state = {"people": 0, "poor_fits": 0, "fits": {}}
        self._detected = _Slot()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._page = _Page(server, capture.image_size) if server is not None else None
        self._faces = np.asarray(self.model.faces, np.int32)

    def warm_up(self, image: np.ndarray, frames: int = 2) -> float:
        """Compile the programs (detection, modules, integration, vertices, overlay) on `image`
        before the capture starts, so the first live frames are not minutes late; returns seconds.
        Nothing is recorded or shown."""
        from ..pipeline.ahead import DetectedChunk
        from ..pipeline.progress import RunProgress
        from ..pipeline.records import read_frame_record, record_path
        from ..pipeline.run import _process_chunk
        from ..pipeline.sources import Frame

        started = time.perf_counter()
        scratch = Path(tempfile.mkdtemp(prefix="fmocap_live_warm_"))
        state = {"people": 0, "poor_fits": 0, "fits": {}}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for n in range(frames):
                    found = list(self.detector(image))[:self.options.max_people or None]
                    chunk = DetectedChunk([Frame(n, f"warm_{n}", image)], [found], [None], 0.0, 0.0)
                    _process_chunk(chunk, scratch, self.model, self.mode, self.config, self.regressors,
                                   self.keypoint_set.num_keypoints, dict.fromkeys(self.seconds, 0.0), state,
                                   RunProgress(False))
                    record = read_frame_record(record_path(scratch, n))
                    if record is not None and record.num_people:
                        vertices = _image_vertices(self.model, record.arrays)
                        quick_overlay(image, list(zip([0] * len(vertices), vertices)), self._faces)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        return time.perf_counter() - started

    # -- the detection thread --------------------------------------------------------------------

    def _detect_loop(self) -> None:
        from ..pipeline.progress import block_interrupts_in_this_thread

        block_interrupts_in_this_thread()
        try:
            while not self._stop.is_set():
                frame = self.capture.take(timeout=0.2)
                if frame is None:
                    if self.capture.ended:
                        break
                    continue
                t0 = time.perf_counter()
                found = self.detector(frame.image)
                if self.options.max_people:
                    found = found[:self.options.max_people]
                self._detected.put((frame, list(found), time.perf_counter() - t0))
        except BaseException as err:  # noqa: BLE001 - raised in the main thread
            self._error = err
        finally:
            self._detected.close()

    # -- the main thread ---------------------------------------------------------------------------

    def run(self, max_frames: int | None = None, on_frame=None) -> LiveStats:
        """Process frames until `max_frames`, the end of the source, or Ctrl-C (re-raised after the
        threads are stopped; the records written so far stay). `on_frame(stats)` after each."""
        if self.record is not None:
            from ..files.atomic_files import atomic_write_json
            from ..pipeline.run import _check_out_dir

            fingerprint = self._fingerprint()
            self.record.mkdir(parents=True, exist_ok=True)
            _check_out_dir(self.record, fingerprint, False)
            atomic_write_json(self.record / "run.json", fingerprint)
        thread = threading.Thread(target=self._detect_loop, name="fmocap-detect", daemon=True)
        thread.start()
        self.capture.start()
        try:
            while max_frames is None or self.stats.processed < max_frames:
                ok, item = self._detected.take(timeout=0.5)
                if not ok:
                    if self._error is not None:
                        raise self._error
                    if self._detected.closed:
                        self.stats.ended = "lost" if self.capture.lost else "end of file"
                        break
                    continue
                self._process(*item)
                if on_frame is not None:
                    on_frame(self.stats)
        except KeyboardInterrupt:
            self.stats.ended = "interrupted"
            raise
        finally:
            self._stop.set()
            thread.join(timeout=10.0)
            self._update_counts()
        return self.stats

    def _update_counts(self) -> None:
        self.stats.captured = self.capture.captured
        self.stats.dropped = self.capture.dropped + self._detected.dropped

    def _process(self, captured, detections, detect_s: float) -> None:
        from ..pipeline.ahead import DetectedChunk
        from ..pipeline.progress import RunProgress
        from ..pipeline.records import read_frame_record, record_path
        from ..pipeline.run import _process_chunk
        from ..pipeline.sources import Frame

        n = self.stats.processed
        stem = "camera" if self.capture.kind == "camera" else Path(str(self.capture.target)).stem or "stream"
        frame = Frame(n, f"{stem}_{captured.index:012d}", captured.image)
        self.seconds["detect"] += detect_s
        chunk = DetectedChunk([frame], [detections], [None], 0.0, detect_s)
        self.write_times.update(_process_chunk(chunk, self.out, self.model, self.mode, self.config, self.regressors,
                                               self.keypoint_set.num_keypoints, self.seconds, self._state,
                                               RunProgress(False)))
        t0 = time.perf_counter()
        path = record_path(self.out, n)
        record = read_frame_record(path)
        if self.record is None:
            path.unlink(missing_ok=True)
        predicted = self.regressors.last[0] if self.regressors.last else []
        kept = [det for det, pred in zip(detections, predicted) if pred is not None]
        track_ids = [det.follows for det in kept]
        vertices = _image_vertices(self.model, record.arrays) if record is not None and record.num_people else []
        t1 = time.perf_counter()
        self.seconds["vertices"] += t1 - t0
        self.stats.people = len(vertices)
        self.stats.processed += 1
        self._update_counts()
        if self._page is not None:
            self._page.show(captured.image, list(zip(track_ids, vertices)), self._faces, self.stats)
        now = time.perf_counter()
        self.seconds["show"] += now - t1
        self.stats.latencies_s.append(now - captured.captured)
        self.stats.sent_at.append(now)
        if self._page is not None:
            self._page.status(self.stats)

    def _fingerprint(self) -> dict:
        fp = self.options.fingerprint(Path("."))
        fp.update(input=str(self.capture.target), command="live")
        return fp

    # -- the end ----------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the detector and remove the temporary records folder (not `--record`'s)."""
        self._stop.set()
        self.detector.close()
        if self.record is None:
            shutil.rmtree(self.out, ignore_errors=True)

    def finalize(self):
        """`--record`: the tracks, BVH and `summary.json` from the records (`exports.finalize_run`)."""
        from ..pipeline.exports import finalize_run

        if self.record is None:
            return None
        self._update_counts()
        stats = self.stats
        source_info = {"kind": self.capture.kind, "frames_captured": stats.captured,
                       "frames_dropped": stats.dropped, "frames_processed": stats.processed,
                       "source_fps": stats.source_fps, "processed_fps": round(stats.fps(), 3),
                       "ended": stats.ended}
        counts = {"people_rejected": self.detector.people_rejected, "hands_dropped": self.detector.hands_dropped}
        fps = stats.fps() or stats.source_fps
        return finalize_run(self.record, self.model, str(self.capture.target), self.options, self.mode,
                            self.keypoint_set, self.notes, fps, write_times=self.write_times,
                            source_info=source_info, modules=self.sources, detector_counts=counts)


class _Remembering:
    """The regressors, remembering the last call's predictions (which detections got a person)."""

    def __init__(self, inner):
        self.inner = inner
        self.last = None

    def predict(self, frames):
        self.last = self.inner.predict(frames)
        return self.last

    def __getattr__(self, name):
        return getattr(self.inner, name)


_VERTEX_PROGRAM = None


def _image_vertices(model, arrays: dict) -> list[np.ndarray]:
    """Each person's (V, 3) image-frame vertices from a record's arrays (exports' program), people
    padded to a power of two so that few programs are compiled."""
    global _VERTEX_PROGRAM
    from ..body.body_model import SmplxParams
    from ..pipeline import exports

    if _VERTEX_PROGRAM is None:
        _VERTEX_PROGRAM = exports._PER_FRAME[exports._image_vertices]
    people = len(arrays["camera"])
    size = 1 << max(people - 1, 0).bit_length()

    def pad(a):
        a = np.asarray(a)
        return np.concatenate([a, np.repeat(a[-1:], size - people, axis=0)]) if size > people else a

    params = SmplxParams(**{name: pad(arrays[name]).astype(np.float32) for name in SmplxParams._fields})
    out = _VERTEX_PROGRAM(model, params, pad(arrays["camera"]).astype(np.float32),
                          pad(arrays["crop_scale"]).astype(np.float32), pad(arrays["crop_top_left"]).astype(np.float32))
    out = np.asarray(out)
    return [out[p] for p in range(people)]


LIGHT_DIR = np.array([-0.3, -0.4, -1.0]) / np.linalg.norm([-0.3, -0.4, -1.0])
"""Towards the light, image frame (as `geometry/render.py`'s default): from the viewer, up left."""
AMBIENT = 0.35
SHADES = 12
SLABS = 12
SUBPIXEL_BITS = 2


def quick_overlay(image_bgr: np.ndarray, people, faces: np.ndarray, alpha: float = 0.85) -> np.ndarray:
    """The meshes drawn over a frame fast enough for live video: the faces turned to the camera,
    flat-shaded (Lambert + ambient), painted far to near with OpenCV's polygon filling in `SLABS`
    depth slabs of `SHADES` shades each (a few dozen calls, not one per triangle), each person in
    its track's colour (`scene.track_colour`). An approximation of `overlay.overlay_frame` (which
    z-buffers every pixel, ~0.15-0.2 s a 640 x 480 frame here): where two surfaces overlap within
    one slab the order can be wrong by a slab's depth.

    Args:
      image_bgr: (H, W, 3) uint8 frame (not modified).
      people: `(track id or None, (V, 3) image-frame vertices)` each.
      faces: (F, 3) triangle indices.
    """
    import cv2

    from .scene import track_colour

    out = image_bgr.copy()
    if not people:
        return out
    canvas = np.zeros_like(image_bgr)  # the shades are never black (ambient): black = not drawn
    polys, depths, shades, colours = [], [], [], []
    for c, (track_id, vertices) in enumerate(people):
        tri = np.asarray(vertices, np.float64)[faces]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(normal, axis=1)
        keep = (normal[:, 2] < 0) & (length > 1e-12)
        tri, normal, length = tri[keep], normal[keep], length[keep]
        lambert = np.abs(normal @ LIGHT_DIR) / length
        shade = np.minimum(((AMBIENT + (1 - AMBIENT) * lambert) * SHADES).astype(np.int32), SHADES - 1)
        polys.append(tri[:, :, :2])
        depths.append(tri[:, :, 2].mean(axis=1))
        shades.append(shade)
        colours.append(np.full(len(tri), c))
    if not sum(len(p) for p in polys):
        return out
    polys, depths = np.concatenate(polys), np.concatenate(depths)
    shades, owner = np.concatenate(shades), np.concatenate(colours)
    rgb = [track_colour(t) for t, _ in people]
    points = np.round(polys * (1 << SUBPIXEL_BITS)).astype(np.int32)
    order = np.argsort(-depths, kind="stable")  # far first
    for slab in np.array_split(order, min(SLABS, len(order))):
        key = owner[slab] * SHADES + shades[slab]
        for k in np.unique(key):
            rows = slab[key == k]
            c, level = divmod(int(k), SHADES)
            r, g, b = rgb[c]
            scale = (level + 0.5) / SHADES
            colour = tuple(max(1.0, v * scale) for v in (b, g, r))
            cv2.fillPoly(canvas, points[rows], colour, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
    drawn = canvas.any(axis=2)
    out[drawn] = (alpha * canvas[drawn] + (1 - alpha) * image_bgr[drawn]).astype(np.uint8)
    return out


class _Page:
    """What the page shows: the overlay image and the status line in the panel, the meshes in 3D."""

    def __init__(self, server, image_size):
        from .scene import PeopleLayer, look_from_the_camera

        self.server = server
        self.image_size = tuple(image_size)
        server.gui.configure_theme(show_share_button=False, control_width="large")
        self.text = server.gui.add_markdown("**frame 0** · waiting for the first frame")
        blank = np.full((*self.image_size, 3), 114, np.uint8)
        self.image = server.gui.add_image(blank, label="camera", format="jpeg", jpeg_quality=JPEG_QUALITY)
        self.people = PeopleLayer(server)
        self._window: list[float] = []
        self.seconds: dict[str, float] = {}
        server.on_client_connect(lambda client: look_from_the_camera(client, self.image_size))

    def show(self, image_bgr, people, faces, stats) -> None:
        t0 = time.perf_counter()
        drawn = quick_overlay(image_bgr, people, faces)
        t1 = time.perf_counter()
        self.image.image = np.ascontiguousarray(drawn[..., ::-1])
        t2 = time.perf_counter()
        self.people.show([(t, v, faces) for t, v in people], self.image_size[0])
        t3 = time.perf_counter()
        for key, s in (("overlay", t1 - t0), ("jpeg", t2 - t1), ("meshes", t3 - t2)):
            self.seconds[key] = self.seconds.get(key, 0.0) + s

    def status(self, stats) -> None:
        now = stats.sent_at[-1]
        self._window = [t for t in stats.sent_at[-60:] if now - t <= 2.0]
        fps = (len(self._window) - 1) / (self._window[-1] - self._window[0]) if len(self._window) > 1 else 0.0
        self.text.content = status_line(stats, fps)


def _options(args):
    from ..pipeline.run import RunOptions, resolve_detector

    options = RunOptions(mode=args.mode, detector="auto", detection_confidence=args.detection_confidence,
                         smplx_model=args.smplx_model, body_checkpoint=args.body_checkpoint,
                         hand_checkpoint=args.hand_checkpoint, hand_mean=args.hand_mean, max_people=args.max_people,
                         chunk=1, exports=LIVE_EXPORTS, progress=False)
    options.check()
    options = resolve_detector(options)
    if options.detector != "mediapipe":
        raise FmocapError("fmocap live detects with MediaPipe: install it (see README)")
    if args.max_frames is not None and args.max_frames < 1:
        raise FmocapError(f"--max-frames must be at least 1, got {args.max_frames}")
    return options


def main_live(args) -> int:
    """`fmocap live` (see the module docstring); returns the exit code."""
    from .capture import NewestFrame
    from .server import start_server

    options = _options(args)
    if args.record is not None:
        from ..pipeline.run import _check_out_dir

        record = Path(args.record)
        if record.exists() and not record.is_dir():
            raise FmocapError(f"--record {record}: not a folder")
        if record.is_dir():
            _check_out_dir(record, {}, False)  # a previous run's records: refuse before opening anything
    capture = NewestFrame(args.camera, start=False)
    loop = None
    server = None
    try:
        loop = LiveLoop(capture, options, record=args.record)
        for note in loop.notes:
            print(f"fmocap: note: {note}", file=sys.stderr)
        print("fmocap: live: compiling the programs on the first frame ...", file=sys.stderr, flush=True)
        warm_s = loop.warm_up(capture.first)
        print(f"fmocap: live: ready in {warm_s:.1f} s; {capture.kind} {capture.target} "
              f"{capture.image_size[1]}x{capture.image_size[0]} at {loop.stats.source_fps or 0:.1f} frames/s",
              file=sys.stderr, flush=True)
        server, _ = start_server(args.port)
        loop._page = _Page(server, capture.image_size)
        try:
            stats = loop.run(args.max_frames)
        except KeyboardInterrupt:
            stats = loop.stats
            print("fmocap: interrupted: finishing", file=sys.stderr, flush=True)
        if stats.ended == "lost":
            why = f" ({capture.error})" if capture.error else ""
            warnings.warn(f"the camera {capture.target} was lost after {stats.captured} frames{why}: keeping the "
                          f"{stats.processed} processed", stacklevel=2)
        capture.close()
        if loop.record is not None:
            import signal

            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C now would leave no summary
            try:
                loop.finalize()
            finally:
                signal.signal(signal.SIGINT, previous)
        print(f"fmocap: {stats.processed} frames processed at {stats.fps():.1f} frames/s, latency median "
              f"{stats.latency_ms(50):.0f} ms, p95 {stats.latency_ms(95):.0f} ms, {stats.dropped} of "
              f"{stats.captured} captured dropped ({stats.ended})"
              + (f"; run folder {loop.record}" if loop.record is not None else ""), file=sys.stderr)
        return 0
    finally:
        capture.close()
        if loop is not None:
            loop.close()
        if server is not None:
            server.stop()
