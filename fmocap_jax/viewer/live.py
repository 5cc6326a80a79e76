"""`fmocap live`: a camera (or a video / stream standing in for one) captured, fitted and shown live
in the browser.

Three threads, each holding at most one frame (latency first: the newest frame is always the one
worked on, an older one waiting is dropped and counted, nothing queues):

    capture (`capture.NewestFrame`)  ->  detect (MediaPipe in video mode, following people from
    one processed frame to the next)  ->  this thread: regress, integrate (copy-and-paste, or the
    optimisation warm-started from each followed person's previous fit): `run.fit_chunk` on a
    one-frame chunk gives the same record `fmocap run` writes (written only with `--record`); then
    the people's image-frame vertices from it, the meshes drawn over the frame (`quick_overlay`),
    and everything pushed to the page.

Detection of the next frame overlaps the rest of this one (MediaPipe releases the GIL), as in
`fmocap run` (`pipeline/ahead.py`). The page (viser, `server.py`) shows the overlay image (JPEG) and
a status line (frame counter, the source's and the processed frame rates, latency median / p95 from
capture to sent, frames dropped) in its panel, and the bodies and hands in its 3D scene
(`scene.PeopleLayer`, orbitable, first seen from where the camera was).

`--record DIR`: the records go into DIR (numbered by processed frame; each record's name carries the
captured frame's number) and at the end `exports.finalize_run` writes the tracks, BVH and
`summary.json` as `fmocap run` does. Without it nothing is written. The end: `--max-frames`, a file
played to its end, Ctrl-C (caught: finalised, exit 0), or a camera / stream lost mid-run (warned,
finalised, exit 0).
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from ..errors import FmocapError
from .quick_overlay import quick_overlay

__all__ = ["LivePage", "LiveStats", "LiveLoop", "main_live", "status_line"]

JPEG_QUALITY = 80
PANEL_IMAGE_WIDTH = 400
"""The overlay image's width in the panel (it is shown about 370 px wide), pixels; a wider frame is
scaled down before the meshes are drawn over it."""
LIVE_EXPORTS = ("bvh",)
"""What `--record` exports besides the records, the per-track motion and `summary.json`."""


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
    latency_parts_s: list = dataclasses.field(default_factory=list)
    """Per processed frame, its latency in parts: `(waiting for the detector, detection, waiting
    for this thread, the rest)`."""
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
      server: a viser server to push to (None: nothing shown, e.g. a test); `page` (a `LivePage`)
        can also be set later.
      record: the run folder (None: nothing is written).
      model: the body model (default: loaded from `options.smplx_model`).
    """

    def __init__(self, capture, options, *, server=None, record: Path | None = None, model=None):
        from ..body.body_model import load_smplx
        from ..integration.keypoints import MEDIAPIPE_HOLISTIC
        from ..pipeline.mediapipe_detector import MediaPipeDetector
        from ..pipeline.run import STAGES, FitCarry, load_regressors, plan_run

        self.capture = capture
        self.options = options
        self.server = server
        self.model = load_smplx(options.smplx_model) if model is None else model
        self.regressors = load_regressors(options, self.model)
        self.plan = plan_run(options, self.regressors, MEDIAPIPE_HOLISTIC)
        """The mode, fit settings, modules and notes (`run.plan_run`, as `fmocap run` plans)."""
        self.detector = MediaPipeDetector(static_image_mode=False, max_people=options.max_people,
                                          min_detection_confidence=options.detection_confidence)
        self.record = None if record is None else Path(record)
        self.stats = LiveStats(source_fps=capture.fps if capture.paced else capture.source_fps)
        self.write_times: dict[int, float] = {}
        self.seconds = dict.fromkeys((*STAGES, "vertices", "show"), 0.0)
        """Wall time per stage over the processed frames: `run.STAGES`, the people's vertices, and
        showing them (drawing and sending)."""
        self._carry = FitCarry()
        self._detected = _Slot()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self.page = LivePage(server, capture.image_size) if server is not None else None
        self._faces = np.asarray(self.model.faces, np.int32)

    def warm_up(self, image: np.ndarray, frames: int = 2) -> float:
        """Compile the programs (detection, modules, integration, vertices) on `image`
        before the capture starts, so the first live frames are not minutes late; returns seconds.
        Nothing is recorded or shown."""
        from ..pipeline.run import FitCarry

        started = time.perf_counter()
        carry = FitCarry()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for n in range(frames):
                found = list(self.detector(image))[:self.options.max_people or None]
                fit = self._fit(n, f"warm_{n}", image, found, 0.0, carry)
                carry = fit.carry
                self._vertices(fit.records[0])
        return time.perf_counter() - started

    def _fit(self, index: int, name: str, image, detections, detect_s: float, carry):
        """One frame fitted (`run.fit_chunk` on a one-frame chunk): a `run.ChunkFit`."""
        from ..pipeline.ahead import DetectedChunk
        from ..pipeline.run import fit_chunk
        from ..pipeline.sources import Frame

        chunk = DetectedChunk([Frame(index, name, image)], [detections], [None], 0.0, detect_s)
        return fit_chunk(chunk, self.model, self.regressors, self.plan, carry)

    def _vertices(self, record) -> list[np.ndarray]:
        from ..pipeline.exports import people_image_vertices

        return people_image_vertices(self.model, record.arrays)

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
                self._detected.put((frame, list(found), t0, time.perf_counter()))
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
            from ..pipeline.run import check_out_dir

            fingerprint = self._fingerprint()
            self.record.mkdir(parents=True, exist_ok=True)
            check_out_dir(self.record, fingerprint, False)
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

    def _process(self, captured, detections, detect_start: float, detect_end: float) -> None:
        from ..pipeline.run import write_records

        taken = time.perf_counter()
        detect_s = detect_end - detect_start
        n = self.stats.processed
        stem = "camera" if self.capture.kind == "camera" else Path(str(self.capture.target)).stem or "stream"
        fit = self._fit(n, f"{stem}_{captured.index:012d}", captured.image, detections, detect_s, self._carry)
        self._carry = fit.carry
        for stage, s in fit.seconds._asdict().items():
            self.seconds[stage] += s
        record = fit.records[0]
        if self.record is not None:
            write_times = write_records(self.record, [record])
            self.seconds["write"] += sum(write_times.values())
            self.write_times.update(write_times)
        t1 = time.perf_counter()
        people = list(zip([p["follows"] for p in record.meta["people"]], self._vertices(record)))
        t2 = time.perf_counter()
        self.seconds["vertices"] += t2 - t1
        self.stats.people = len(people)
        self.stats.processed += 1
        self._update_counts()
        if self.page is not None:
            self.page.show(captured.image, people, self._faces, self.stats)
        now = time.perf_counter()
        self.seconds["show"] += now - t2
        self.stats.latencies_s.append(now - captured.captured)
        self.stats.latency_parts_s.append((detect_start - captured.captured, detect_s, taken - detect_end, now - taken))
        self.stats.sent_at.append(now)
        if self.page is not None:
            self.page.status(self.stats)

    def _fingerprint(self) -> dict:
        fp = self.options.fingerprint(Path("."))
        fp.update(input=str(self.capture.target), command="live")
        return fp

    # -- the end ----------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the detector."""
        self._stop.set()
        self.detector.close()

    def finalize(self):
        """`--record`: the tracks, BVH and `summary.json` from the records (`exports.finalize_run`)."""
        from ..pipeline.exports import RunFacts, finalize_run

        if self.record is None:
            return None
        self._update_counts()
        stats = self.stats
        source_info = {"kind": self.capture.kind, "frames_captured": stats.captured,
                       "frames_dropped": stats.dropped, "frames_processed": stats.processed,
                       "source_fps": stats.source_fps, "processed_fps": round(stats.fps(), 3),
                       "ended": stats.ended}
        counts = dict(self.detector.counts)
        facts = RunFacts(input_path=str(self.capture.target), mode=self.plan.mode, detector=self.options.detector,
                         keypoint_set=self.plan.keypoint_set, fps=stats.fps() or stats.source_fps,
                         modules=self.plan.modules, source=source_info, detector_counts=counts,
                         notes=self.plan.notes, write_times=self.write_times)
        return finalize_run(self.record, self.model, facts, self.options.output_options())


class LivePage:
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
        look_from_the_camera(server, self.image_size)

    def show(self, image_bgr, people, faces, stats) -> None:
        import cv2

        t0 = time.perf_counter()
        height, width = image_bgr.shape[:2]
        scale = min(1.0, PANEL_IMAGE_WIDTH / width)
        if scale < 1.0:  # drawn at the size the panel shows it
            image_bgr = cv2.resize(image_bgr, (PANEL_IMAGE_WIDTH, max(1, round(height * scale))),
                                   interpolation=cv2.INTER_AREA)
        drawn = quick_overlay(image_bgr, [(t, v * np.array([scale, scale, 1.0], np.float32)) for t, v in people],
                              faces)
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
    from ..pipeline.run import print_notes
    from .capture import NewestFrame
    from .server import start_server

    options = _options(args)
    if args.record is not None:
        from ..pipeline.run import check_out_dir

        record = Path(args.record)
        if record.exists() and not record.is_dir():
            raise FmocapError(f"--record {record}: not a folder")
        if record.is_dir():
            check_out_dir(record, {}, False)  # a previous run's records: refuse before opening anything
    capture = NewestFrame(args.camera, start=False)
    loop = None
    server = None
    try:
        loop = LiveLoop(capture, options, record=args.record)
        print_notes(loop.plan.notes)
        print("fmocap: live: compiling the programs on the first frame ...", file=sys.stderr, flush=True)
        warm_s = loop.warm_up(capture.first)
        print(f"fmocap: live: ready in {warm_s:.1f} s; {capture.kind} {capture.target} "
              f"{capture.image_size[1]}x{capture.image_size[0]} at {loop.stats.source_fps or 0:.1f} frames/s",
              file=sys.stderr, flush=True)
        server, _ = start_server(args.port)
        loop.page = LivePage(server, capture.image_size)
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
