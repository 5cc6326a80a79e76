"""MediaPipe's own calculator graphs, run offline from the models in the mediapipe 0.10.14 wheel.

mediapipe 0.10.14's legacy solutions (`mp.solutions.pose.Pose`, `Hands`, `FaceDetection`) each track
one stream and `Pose` keeps one person, but the wheel registers the subgraphs they are built of, and
`solution_base.SolutionBase` runs any graph of them with the models already in the wheel: nothing is
downloaded and no package is added. `MediaPipeGraphs` holds one-node graphs of those subgraphs
(`GRAPHS`: regions in, landmarks or detections out; stateless), two of each, one per lane: each graph
runs on one core and `SolutionBase.process` releases the GIL, so `on_two_lanes` runs independent calls
on both cores at once, with the results in the order of the calls.

Regions (`Roi`) are rotated squares of the full image in pixels; MediaPipe crops and rotates a region
to its model's input itself and projects the landmarks back to full-image coordinates, so no
coordinate is mapped by hand.

Quiet: mediapipe 0.10.14's native code logs through absl before `absl::InitializeLog()`, which goes
straight to the process's stderr whatever GLOG_minloglevel, TF_CPP_MIN_LOG_LEVEL or
`absl.logging.set_verbosity` say (measured), and its protobuf use warns that
`SymbolDatabase.GetPrototype()` is deprecated on every run. So while graphs are built and run
(`quiet_native_stderr`), file descriptor 2 goes to a temporary file (construction runs each graph once
on a blank image, so their models are opened, and log, inside that window rather than later from
MediaPipe's threads), and afterwards every line but the libraries' known chatter (`is_native_noise`)
is written to stderr; error and fatal lines (`E...`, `F...`) and anything else stay. The protobuf
deprecation warning alone is filtered out of Python's warnings.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import re
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import NamedTuple

import numpy as np

from ..errors import FmocapError
from .progress import block_interrupts_in_this_thread

__all__ = [
    "GRAPHS",
    "MediaPipeGraphs",
    "NUM_HAND_LANDMARKS",
    "NUM_POSE_LANDMARKS",
    "Roi",
    "as_bgr_uint8",
    "is_native_noise",
    "one_node_graph",
    "quiet_native_stderr",
]

NUM_POSE_LANDMARKS = 33
"""Landmarks the pose landmark model outputs per person."""
NUM_HAND_LANDMARKS = 21
"""Landmarks the hand landmark model outputs per hand."""

_NATIVE_NOISE = re.compile(
    rb"[IW]\d{4} [\d:.]+ +\d+ [^\]\s]+:\d+\] "  # absl / glog INFO and WARNING lines
    rb"|INFO: Created TensorFlow Lite XNNPACK delegate for CPU\."
    rb"|WARNING: All log messages before absl::InitializeLog\(\) is called are written to STDERR")
_PROTOBUF_DEPRECATION = r"SymbolDatabase\.GetPrototype\(\) is deprecated"


def is_native_noise(line: bytes) -> bool:
    """Whether a line MediaPipe's native code wrote to stderr is its routine chatter (absl/glog
    INFO and WARNING lines, TFLite's delegate notice, absl's pre-initialisation notice), not an
    error (`E...` / `F...` lines and anything else are kept)."""
    return _NATIVE_NOISE.match(line.lstrip()) is not None


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Inside the block, file descriptor 2 writes to a temporary file; at its end the lines that
    are not `is_native_noise` go to the real stderr. Without a usable descriptor 2, nothing changes."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            kept = [line for line in captured.read().splitlines(keepends=True) if not is_native_noise(line)]
            if kept:
                os.write(2, b"".join(kept))


def as_bgr_uint8(image: np.ndarray) -> np.ndarray:
    """An (H, W, 3) uint8 BGR image from (H, W, 3) BGR, (H, W, 4) BGRA (alpha dropped), (H, W) or
    (H, W, 1) grayscale, in uint8 or uint16 (the high byte kept)."""
    array = np.asarray(image)
    if array.dtype == np.uint16:
        array = (array >> 8).astype(np.uint8)
    elif array.dtype != np.uint8:
        raise ValueError(f"expected a uint8 or uint16 BGR, BGRA or grayscale image, got dtype {array.dtype}")
    if array.ndim == 2:
        array = array[:, :, None]
    if array.ndim != 3 or array.shape[2] not in (1, 3, 4) or array.shape[0] < 1 or array.shape[1] < 1:
        raise ValueError(f"expected an (H, W, 3) BGR, (H, W, 4) BGRA or (H, W) grayscale uint8 image, "
                         f"got shape {array.shape}")
    if array.shape[2] == 1:
        array = np.repeat(array, 3, axis=2)
    return array[:, :, :3]


class Roi(NamedTuple):
    """A rotated square region of an image, pixels: centre, side, rotation (radians, MediaPipe's
    sign: the region's up direction turned clockwise from the image's)."""

    cx: float
    cy: float
    size: float
    rotation: float


def one_node_graph(calculator: str, inputs: Sequence[str], outputs: Sequence[str],
                   side_inputs: Sequence[str] = ()) -> str:
    """A MediaPipe graph config (text format) running one registered (sub)graph, its streams and side
    packets passed through under the same names (`"TAG:name"`)."""
    def lines(kind: str, items: Sequence[str], indent: str = "") -> str:
        return "".join(f'{indent}{kind}: "{item}"\n' for item in items)

    streams = (("input_stream", inputs), ("input_side_packet", side_inputs), ("output_stream", outputs))
    outer = "".join(lines(kind, items) for kind, items in streams)
    inner = "".join(lines(kind, items, "  ") for kind, items in streams)
    return f'{outer}node {{\n  calculator: "{calculator}"\n{inner}}}\n'


class GraphSpec(NamedTuple):
    """One graph of `GRAPHS`: its config, its fixed side packets, and the calculator parameter that
    takes its score threshold (`MediaPipeGraphs(thresholds=...)`)."""

    config: str
    side_inputs: Mapping[str, object]
    threshold_param: str
    takes_roi: bool


_COMPLEXITY = {"model_complexity": 1}  # the "full" models, the ones the wheel ships
GRAPHS: dict[str, GraphSpec] = {
    # BlazePose's person detector on a whole image (letterboxed to 224 x 224): all its detections after
    # its own non-maximum suppression, each with its two alignment points (hip centre, body-circle top).
    "pose_detector": GraphSpec(
        one_node_graph("PoseDetectionCpu", ["IMAGE:image"], ["DETECTIONS:detections"]), {},
        "posedetectioncpu__TensorsToDetectionsCalculator.min_score_thresh", False),
    # The pose landmark model on a region, resized to 256 x 256: 33 landmarks, world landmarks, the
    # alignment points for the next region, and its person mask projected onto the whole image.
    "pose_landmarks": GraphSpec(
        one_node_graph("PoseLandmarkByRoiCpu", ["IMAGE:image", "ROI:roi"],
                       ["LANDMARKS:landmarks", "WORLD_LANDMARKS:world_landmarks",
                        "AUXILIARY_LANDMARKS:auxiliary_landmarks", "SEGMENTATION_MASK:segmentation_mask"],
                       ["MODEL_COMPLEXITY:model_complexity", "ENABLE_SEGMENTATION:enable_segmentation"]),
        {**_COMPLEXITY, "enable_segmentation": True},
        "poselandmarkbyroicpu__tensorstoposelandmarksandsegmentation__ThresholdingCalculator.threshold", True),
    # The hand landmark model on a region (Hands without its palm detector): 21 landmarks, world
    # landmarks, a handedness label (selfie convention).
    "hand_landmarks": GraphSpec(
        one_node_graph("HandLandmarkCpu", ["IMAGE:image", "ROI:roi"],
                       ["LANDMARKS:landmarks", "WORLD_LANDMARKS:world_landmarks", "HANDEDNESS:handedness"],
                       ["MODEL_COMPLEXITY:model_complexity"]),
        _COMPLEXITY, "handlandmarkcpu__ThresholdingCalculator.threshold", True),
    # The palm detector on a whole image (192 x 192 input): palm boxes, each with 7 keypoints
    # (0 the wrist, 2 the middle finger's knuckle).
    "palm_detector": GraphSpec(
        one_node_graph("PalmDetectionCpu", ["IMAGE:image"], ["DETECTIONS:detections"],
                       ["MODEL_COMPLEXITY:model_complexity"]),
        _COMPLEXITY, "palmdetectioncpu__TensorsToDetectionsCalculator.min_score_thresh", False),
    # BlazeFace full range (192 x 192 input, small and distant faces): face boxes, each with 6
    # keypoints (MediaPipe's order: right eye, left eye, nose tip, mouth centre, right ear, left ear).
    "face_detector": GraphSpec(
        one_node_graph("FaceDetectionFullRangeCpu", ["IMAGE:image"], ["DETECTIONS:detections"]), {},
        "facedetectionfullrangecpu__facedetectionfullrange__facedetection__TensorsToDetectionsCalculator"
        ".min_score_thresh", False),
}


class MediaPipeGraphs:
    """Two lanes of each named graph of `GRAPHS`; construct once, call `process` (one call) or
    `on_two_lanes` (independent calls on both cores), `close` at the end.

    Args:
      thresholds: per graph name to build, its score threshold (0..1: a detector's minimum score, a
        landmark model's minimum presence).
    Raises:
      FmocapError: mediapipe (the `detect` extra) cannot be imported or lacks `mp.solutions`.
    """

    def __init__(self, thresholds: Mapping[str, float]):
        unknown = sorted(set(thresholds) - set(GRAPHS))
        if unknown:
            raise ValueError(f"unknown MediaPipe graphs {unknown}: the graphs are {sorted(GRAPHS)}")
        try:
            import mediapipe as mp
        except ImportError as exc:
            raise FmocapError(f"--detector mediapipe needs mediapipe ({exc}): install the project's "
                              "`detect` extra in an environment without opencv-python-headless "
                              "(see README)") from None
        if getattr(mp, "solutions", None) is None:
            raise FmocapError(f"mediapipe {getattr(mp, '__version__', '?')} lacks the legacy "
                              "mp.solutions API: install the `detect` extra (mediapipe==0.10.14)")
        from mediapipe.framework.formats import rect_pb2
        from mediapipe.python import solution_base

        warnings.filterwarnings("ignore", message=_PROTOBUF_DEPRECATION, category=UserWarning)
        self._rect = rect_pb2.NormalizedRect
        blank = np.zeros((64, 64, 3), np.uint8)  # nobody: opens the graphs' models now
        region = {"image": blank, "roi": self.normalized(Roi(32, 32, 64, 0), blank.shape)}
        self._graphs: dict[str, tuple] | None = {}
        with quiet_native_stderr():
            for name, threshold in thresholds.items():
                spec = GRAPHS[name]
                lanes = tuple(solution_base.SolutionBase(
                    graph_config=spec.config, side_inputs=dict(spec.side_inputs) or None,
                    calculator_params={spec.threshold_param: float(threshold)}) for _ in range(2))
                for graph in lanes:
                    graph.process(region if spec.takes_roi else blank)
                self._graphs[name] = lanes
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max_workers=2, thread_name_prefix="mediapipe", initializer=block_interrupts_in_this_thread)

    def normalized(self, roi: Roi, shape):
        """`roi` as MediaPipe's `NormalizedRect` for an image of `shape` (H, W, ...)."""
        height, width = shape[:2]
        return self._rect(x_center=roi.cx / width, y_center=roi.cy / height, width=roi.size / width,
                          height=roi.size / height, rotation=roi.rotation)

    def process(self, name: str, rgb: np.ndarray, roi: Roi | None = None, lane: int = 0):
        """One graph's outputs (a `NamedTuple` of MediaPipe's messages, None where nothing was found)
        on an RGB uint8 image, on a region of it for the landmark models."""
        if self._graphs is None:
            raise ValueError("the MediaPipe graphs are closed")
        graph = self._graphs[name][lane]
        if GRAPHS[name].takes_roi:
            return graph.process({"image": rgb, "roi": self.normalized(roi, rgb.shape)})
        return graph.process(rgb)

    def on_two_lanes(self, work: Callable[[object, int], object], items: Sequence) -> list:
        """`[work(item, lane) for item in items]`, with the items split between the two lanes' graphs
        run concurrently (even-numbered items on lane 0, odd ones on lane 1, each lane in order)."""
        if len(items) < 2:
            return [work(item, 0) for item in items]
        halves = list(self._pool.map(lambda lane: [work(item, lane) for item in items[lane::2]], (0, 1)))
        results = [None] * len(items)
        results[0::2], results[1::2] = halves
        return results

    def close(self) -> None:
        """Frees the graphs (again: nothing); `process` cannot be called afterwards."""
        if self._graphs is not None:
            self._pool.shutdown()
            with quiet_native_stderr():
                for lanes in self._graphs.values():
                    for graph in lanes:
                        graph.close()
            self._graphs = None
