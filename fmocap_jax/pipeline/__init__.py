"""The motion-capture pipeline (paper section 4.1): frames in, per-track whole-body motion out.

`run_pipeline` (the `fmocap run` command) streams an image, a folder or a video through detection
(`openpose`, `mediapipe_detector`, `detection`), the body and hand modules (`modules`), the
integration (`integrate`), per-frame records (`records`), then links tracks (`tracking`) and writes
the outputs (`exports`, FrankMocap's pickles `frankmocap_pkl`, `overlay`), telling the user how
far it is and stopping cleanly on Ctrl-C (`progress`). `demo_clip`, `simulated` and `accuracy` serve
the demo.
"""

from .detection import Detection as Detection
from .detection import detection_from_keypoints as detection_from_keypoints
from .mediapipe_detector import MediaPipeDetector as MediaPipeDetector
from .modules import NetworkRegressors as NetworkRegressors
from .modules import PersonPrediction as PersonPrediction
from .openpose import OpenPoseFolder as OpenPoseFolder
from .openpose import read_openpose_frame as read_openpose_frame
from .openpose import write_openpose_frame as write_openpose_frame
from .run import RunOptions as RunOptions
from .run import RunReport as RunReport
from .run import run_pipeline as run_pipeline
from .simulated import SimulatedRegressors as SimulatedRegressors
from .tracking import link_tracks as link_tracks
from .tracking import Tracker as Tracker
