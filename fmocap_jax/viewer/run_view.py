"""`fmocap view DIR`: a finished run in the browser, over time.

The page (viser, `server.py`): the 3D scene holds each person of the current frame as its SMPL-X
mesh in its track's colour (`scene.PeopleLayer`, the image frame turned to the scene's, viewed from
where the camera was); the control panel holds the frame's image with the meshes over it, the
timeline (a frame slider, a play/pause button playing at the source's frame rate, the line
`frame i / n, k people`) and, per track, plots over the frames (the fit's reprojection error, elbow
and knee flexion) and which modules ran.

The frame's image: the run's own `render/NNNNNN.png` (`--render png`: the overlay and side view as
`fmocap run` drew them, its side view cut off) where there is one, else the input frame (decoded again from the run's
input) with the meshes drawn over it by `overlay.overlay_frame`, each track in its colour. Input
moved or deleted: the meshes and plots are still shown, the panel says the input is missing.

Meshes are computed from the tracks (smoothed when the run was), a batch of frames of a track at a
time (one jitted program, `exports.in_batches`) and kept (`MeshCache`); images are kept for the
last `IMAGE_CACHE` frames, so scrubbing back and forth and replaying cost no recomputation.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import FmocapError
from .run_folder import RunFolder, modules_markdown, open_run_folder, status_line, track_series

__all__ = ["FrameImages", "MeshCache", "RunView", "main_view"]

IMAGE_CACHE = 256
"""Frame images kept (RGB, at most a few hundred kB each)."""
MESH_BATCH = 16
"""Frames of a track whose vertices are computed together (one compiled program serves every batch)."""
MAX_MESH_BATCHES = 128
"""Batches of vertices kept (each 16 x V x 3 float32: about 2 MB for SMPL-X), oldest dropped first."""


class MeshCache:
    """Image-frame vertices of each track's people, computed a batch of the track's frames at a time.

    `vertices(track_id, row)` -> (V, 3) float32, image frame (x right, y down, pixels; z depth in
    pixels, larger = farther), as `camera.body_camera_to_image` makes them from the track's SMPL-X
    parameters, body camera and crop.
    """

    def __init__(self, model, tracks: dict[int, dict[str, np.ndarray]], batch: int = MESH_BATCH,
                 max_batches: int = MAX_MESH_BATCHES):
        self._model = model
        self._tracks = tracks
        self._batch = batch
        self._max = max_batches
        self._batches: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def vertices(self, track_id: int, row: int) -> np.ndarray:
        from ..pipeline.exports import image_vertices, in_batches

        key = (track_id, row // self._batch)
        with self._lock:
            if key not in self._batches:
                track = self._tracks[track_id]
                rows = np.arange(key[1] * self._batch, min((key[1] + 1) * self._batch, len(track["camera"])))
                (_, verts), = in_batches(image_vertices, self._model, track, rows, batch=self._batch)
                self._batches[key] = verts.astype(np.float32)
                while len(self._batches) > self._max:
                    self._batches.popitem(last=False)
            self._batches.move_to_end(key)
            return self._batches[key][row % self._batch]


class FrameImages:
    """The frame's image for the panel: (H, W', 3) uint8 RGB, or None with `problem` saying why.

    Sources, in order: the run's render PNG of the frame (its overlay; a side view is cut off, the
    3D view shows the people from any side); the input frame with the meshes drawn over
    it (`overlay.overlay_frame`, one pass per person from the farthest to the nearest, each in its
    track's colour, no side view). A video is read on sequentially and reopened only to jump back or
    far ahead.
    """

    def __init__(self, run: RunFolder, meshes: MeshCache, faces: np.ndarray, cache: int = IMAGE_CACHE):
        self._run = run
        self._meshes = meshes
        self._faces = faces
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._size = cache
        self._source = None
        self._frames = None
        self._next = None  # the index the open frame iterator yields next
        self._lock = threading.Lock()
        self.problem: str | None = None
        """Why input frames cannot be shown (the input is missing or unreadable), None while they can."""
        if not all(self._run.render_pngs) and not run.input_path.exists():
            self.problem = f"input not found: {run.input_path} (moved?): meshes and plots only"

    def image(self, frame: int) -> np.ndarray | None:
        with self._lock:
            if frame in self._cache:
                self._cache.move_to_end(frame)
                return self._cache[frame]
            image = self._make(frame)
            if image is not None:
                self._cache[frame] = image
                while len(self._cache) > self._size:
                    self._cache.popitem(last=False)
            return image

    def _make(self, frame: int) -> np.ndarray | None:
        import cv2

        png = self._run.render_pngs[frame] if self._run.render_pngs else None
        if png is not None:
            bgr = cv2.imread(str(png), cv2.IMREAD_COLOR)
            size = self._run.image_sizes[frame]
            if bgr is not None and size is not None and bgr.shape[:2] == (size[0], 2 * size[1]):
                bgr = bgr[:, : size[1]]  # the render's side view: the page's 3D view shows more
            if bgr is not None:
                return np.ascontiguousarray(bgr[:, :, ::-1])
        bgr = self._input_frame(frame)
        if bgr is None:
            return None
        return np.ascontiguousarray(self._overlay(bgr, frame)[:, :, ::-1])

    def _overlay(self, bgr: np.ndarray, frame: int) -> np.ndarray:
        from ..pipeline.overlay import overlay_frame
        from .scene import track_colour

        people = [(t, self._meshes.vertices(t, row)) for t, row in self._run.people_at(frame)]
        people.sort(key=lambda p: -float(np.mean(p[1][:, 2])))  # farthest first: nearer ones drawn over
        for t, verts in people:
            r, g, b = track_colour(t)
            bgr = overlay_frame(bgr, [(verts, self._faces)], side_view=False, color=(b / 255, g / 255, r / 255))
        return bgr

    def _input_frame(self, frame: int) -> np.ndarray | None:
        from ..pipeline.sources import open_source

        if self.problem is not None:
            return None
        try:
            if self._source is None:
                self._source = open_source(self._run.input_path)
            if self._frames is None or self._next is None or not (self._next <= frame < self._next + 32):
                self._frames, self._next = self._source.frames(start=frame), frame
            for decoded in self._frames:
                self._next = decoded.index + 1
                if decoded.index == frame:
                    return decoded.image
                if decoded.index > frame:
                    break
            self._frames = None
        except FmocapError as err:
            self.problem = f"{err}: meshes and plots only"
        return None


def _plots(server, run: RunFolder) -> None:
    """Per track, a folder with its reprojection error and joint angles over the frames, and its modules."""
    from viser import uplot

    from .scene import track_colour

    angle_dash = {"left elbow": (), "right elbow": (6.0, 3.0), "left knee": (2.0, 2.0), "right knee": (8.0, 2.0, 2.0, 2.0)}
    angle_colour = {"left elbow": "#d9480f", "right elbow": "#1971c2", "left knee": "#e8590c", "right knee": "#1864ab"}
    x_axis = uplot.Scale(time=False, auto=False, range=(0.0, float(max(run.num_frames - 1, 1))))  # frames, not dates
    for t in run.track_ids:
        s = track_series(run.tracks[t])
        colour = "#%02x%02x%02x" % track_colour(t)
        with server.gui.add_folder(f"track {t} ({len(s.frames)} frames)", expand_by_default=t == run.track_ids[0]):
            fitted = np.isfinite(s.reproj_px)  # frames without a value (no keypoints to compare) are left out
            if fitted.any():
                server.gui.add_uplot((s.frames[fitted], s.reproj_px[fitted]),
                                     (uplot.Series(label="frame"),
                                      uplot.Series(label="reprojection px", stroke=colour, width=2)),
                                     title="reprojection error (px)", scales={"x": x_axis}, aspect=2.0)
            else:
                server.gui.add_markdown("*no reprojection error recorded*")
            server.gui.add_uplot(
                (s.frames, *s.angles.values()),
                (uplot.Series(label="frame"),
                 *(uplot.Series(label=name, stroke=angle_colour[name], dash=angle_dash[name], width=1.5)
                   for name in s.angles)),
                title="flexion (degrees)", scales={"x": x_axis}, aspect=1.6)
            server.gui.add_markdown(modules_markdown(run.summary, t))


class RunView:
    """The page of one run: builds the GUI and scene on `server`, shows a frame on request.

    `show(frame)` is safe from any thread (the slider's callbacks, the player); requests that pile up
    while a frame is being made are coalesced to the latest.
    """

    def __init__(self, server, run: RunFolder, model):
        from .scene import PeopleLayer, look_from_the_camera

        self.server = server
        self.run = run
        self.faces = np.asarray(model.faces, np.uint32)
        self.meshes = MeshCache(model, run.tracks)
        self.images = FrameImages(run, self.meshes, np.asarray(model.faces))
        self.people = PeopleLayer(server)
        self._lock = threading.Lock()
        self._wanted = 0
        self._shown: int | None = None
        self._playing = threading.Event()
        self._stop = threading.Event()
        n = run.num_frames
        size = run.image_size
        look_from_the_camera(server, size)

        gui = server.gui
        gui.configure_theme(control_width="large", show_share_button=False)  # room for the frame's image
        gui.add_markdown(f"**{run.path.name}**: {n} frames, {len(run.tracks)} track(s), "
                         f"{run.summary.get('mode', '?')}, {run.fps:g} fps")
        first = self.images.image(0)
        self.image = gui.add_image(first if first is not None else np.zeros((8, 8, 3), np.uint8), label="frame",
                                   format="jpeg", jpeg_quality=85, visible=first is not None)
        self.note = gui.add_markdown(f"*{self.images.problem}*" if self.images.problem else "",
                                     visible=self.images.problem is not None)
        self.status = gui.add_markdown(status_line(0, n, len(run.people_at(0))))
        self.slider = gui.add_slider("frame", min=0, max=max(n - 1, 0), step=1, initial_value=0,
                                     disabled=n <= 1)
        self.play = gui.add_button("play", icon="player-play", disabled=n <= 1)
        self.slider.on_update(lambda _: self.show(int(self.slider.value)))
        self.play.on_click(lambda _: self.toggle())
        _plots(server, run)
        self.show(0)
        self._player = threading.Thread(target=self._play_loop, name="fmocap-view-player", daemon=True)
        self._player.start()

    def show(self, frame: int) -> None:
        """Put `frame`'s people in the scene, its image and its status line on the page."""
        self._wanted = frame
        with self._lock:
            frame = self._wanted
            if frame == self._shown:
                return
            people = self.run.people_at(frame)
            meshes = [(t, self.meshes.vertices(t, row), self.faces) for t, row in people]
            image = self.images.image(frame)
            height = self.run.image_sizes[frame][0] if self.run.image_sizes[frame] else self.run.image_size[0]
            with self.server.atomic():
                self.people.show(meshes, height)
                if image is not None:
                    self.image.image = image
                self.image.visible = image is not None
                if self.images.problem:
                    self.note.content = f"*{self.images.problem}*"
                    self.note.visible = True
                self.status.content = status_line(frame, self.run.num_frames, len(people))
            self._shown = frame

    def toggle(self) -> None:
        """Play from the current frame (from the start when at the end), or pause."""
        if self._playing.is_set():
            self._playing.clear()
            self.play.label, self.play.icon = "play", "player-play"
        else:
            if int(self.slider.value) >= self.run.num_frames - 1:
                self.slider.value = 0
            self.play.label, self.play.icon = "pause", "player-pause"
            self._playing.set()

    def _play_loop(self) -> None:
        """While playing, move the slider to the frame due at the source's rate (frames that take
        longer to make than a frame's time are skipped, so playback keeps the clip's speed)."""
        from ..pipeline.progress import block_interrupts_in_this_thread

        block_interrupts_in_this_thread()
        while not self._stop.is_set():
            if not self._playing.wait(0.1):
                continue
            start, first = time.perf_counter(), int(self.slider.value)
            while self._playing.is_set() and not self._stop.is_set():
                due = first + int((time.perf_counter() - start) * self.run.fps)
                if due >= self.run.num_frames:
                    self.slider.value = self.run.num_frames - 1
                    self.toggle()
                    break
                if due != int(self.slider.value):
                    self.slider.value = due  # calls show() through the slider's callback
                time.sleep(max(0.0, start + (due + 1 - first) / self.run.fps - time.perf_counter()))

    def close(self) -> None:
        """Stop the player (before the server stops: no update is sent to a closed page)."""
        self._stop.set()
        self._playing.clear()
        self._player.join(timeout=2.0)


def main_view(args) -> int:
    """`fmocap view DIR [--port N] [--smplx-model PATH]`: serve the run's page until Ctrl-C (exit 0).

    Raises:
      FmocapError: the folder cannot be shown (one line naming what is missing), viser is not
        installed, or no port is free.
    """
    import sys

    run = open_run_folder(args.run_dir)
    model_path = args.smplx_model if getattr(args, "smplx_model", None) is not None else run.smplx_model
    if model_path is not None and not Path(model_path).is_file():
        raise FmocapError(f"SMPL-X model not found: {model_path} (the run's; pass --smplx-model)")
    from ..body.body_model import load_smplx
    from .server import start_server

    model = load_smplx(model_path)
    if run.people_at(0):  # compile the vertex program before the page is announced
        t, row = run.people_at(0)[0]
        MeshCache(model, {t: run.tracks[t]}).vertices(t, row)
    server, _ = start_server(args.port)
    view = None
    try:
        view = RunView(server, run, model)
        print(f"fmocap view: {run.path}: {run.num_frames} frames, {len(run.tracks)} track(s); Ctrl-C stops",
              file=sys.stderr, flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        return 0
    finally:
        if view is not None:
            view.close()
        server.stop()
