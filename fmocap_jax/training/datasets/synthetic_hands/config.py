"""The synthetic hands' configuration: every range the generator draws from, and the names it accepts."""

from __future__ import annotations

import dataclasses

import numpy as np

from ....regressors.preprocess import HAND_MARGIN

DATASET_NAME = "synthetic"

ORIENTATION_MODES = ("uniform", "palm_cone")
BACKGROUND_KINDS = ("gradient", "blobs", "stripes")
VISIBILITY_MODES = ("in_image", "unoccluded")

SKIN_TONES_BGR: tuple[tuple[float, float, float], ...] = (
    (0.77, 0.88, 1.00),  # RGB (255, 224, 196), very light
    (0.71, 0.80, 1.00),  # RGB (255, 205, 180)
    (0.65, 0.76, 0.95),  # RGB (241, 194, 167)
    (0.41, 0.67, 0.88),  # RGB (224, 172, 105)
    (0.35, 0.53, 0.78),  # RGB (198, 134, 89)
    (0.26, 0.40, 0.63),  # RGB (160, 102, 66)
    (0.14, 0.33, 0.55),  # RGB (141, 85, 36)
    (0.13, 0.22, 0.36),  # RGB (92, 56, 33), very dark
)
"""Base skin colours, (B, G, R) in 0..1, from very light to very dark."""



def _check_range(name: str, value, lo: float = -np.inf, hi: float = np.inf) -> None:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        low = high = np.nan
    if not (np.isfinite(low) and np.isfinite(high) and lo <= low <= high <= hi):
        raise ValueError(f"SyntheticHandConfig.{name} must be a finite range (lo, hi) with "
                         f"{lo} <= lo <= hi <= {hi}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class SyntheticHandConfig:
    """The ranges `SyntheticHands` draws from. Angles in degrees, lengths in metres.

    Finger angles are absolute (flat-hand convention) and measured about the anatomical axes of
    `finger_joint_frames`: flexion > 0 curls towards the palm, abduction > 0 turns towards the
    thumb side, twist about the bone. A finger's curl `c` in 0..1 maps each flexion range
    `(lo, hi)` to `lo + c (hi - lo)`.
    """

    # --- finger pose --------------------------------------------------------------------------
    finger_mcp_flexion_deg: tuple[float, float] = (-15.0, 85.0)
    """Knuckle (index1, middle1, ...) flexion over curl 0..1; < 0 is hyperextension."""
    finger_pip_flexion_deg: tuple[float, float] = (-5.0, 100.0)
    """Middle joint (index2, ...) flexion over curl 0..1."""
    finger_dip_flexion_deg: tuple[float, float] = (-5.0, 75.0)
    """End joint (index3, ...) flexion over curl 0..1."""
    finger_spread_deg: tuple[float, float, float, float] = (18.0, 6.0, 22.0, 12.0)
    """Largest knuckle abduction of index, middle, pinky, ring (SMPL-X order): the index spreads
    towards the thumb, ring and pinky away from it, the middle finger either way."""
    spread_range: tuple[float, float] = (-0.3, 1.0)
    """Per-sample spread factor (times `finger_spread_deg`; < 0 presses the fingers together)."""
    spread_flexion_damping: float = 0.6
    """Spread is scaled by `1 - damping * curl` (a fist cannot spread its fingers)."""
    closure_coupling: float = 0.6
    """Curl of a finger = `coupling * g + (1 - coupling) * u_finger`, g and u ~ U(0, 1)."""
    closure_noise: float = 0.1
    """Std of independent noise added to the curl of each joint (in curl units, then clipped)."""
    thumb_cmc_flexion_deg: tuple[float, float] = (-15.0, 40.0)
    """thumb1 flexion across the palm (towards the little finger's knuckle) over curl 0..1."""
    thumb_cmc_palmar_deg: tuple[float, float] = (-10.0, 35.0)
    """thumb1 palmar abduction (out of the palm's plane, to the palm side), uniform."""
    thumb_cmc_twist_deg: tuple[float, float] = (-15.0, 15.0)
    """thumb1 twist about its bone, uniform."""
    thumb_mcp_flexion_deg: tuple[float, float] = (-10.0, 50.0)
    """thumb2 flexion over curl 0..1."""
    thumb_ip_flexion_deg: tuple[float, float] = (-15.0, 70.0)
    """thumb3 flexion over curl 0..1."""
    joint_noise_deg: float = 4.0
    """Std of Gaussian noise on every angle of every finger joint (clipped at 3 std)."""
    wrist_flexion_deg: tuple[float, float] = (-45.0, 45.0)
    """Bend of the wrist between forearm and hand (> 0 towards the palm), uniform; only the rendered
    forearm's direction depends on it, not the hand's pose or orientation."""
    wrist_deviation_deg: tuple[float, float] = (-15.0, 15.0)
    """Sideways bend of the wrist (> 0 towards the thumb), uniform."""
    max_forearm_towards_camera_deg: float = 50.0
    """Orientation and wrist bend are redrawn while the forearm (wrist to elbow) points towards the
    camera by more than this angle out of the image plane (it would hide the hand); 90 keeps all."""

    # --- shape, orientation, placement --------------------------------------------------------
    betas_std: float = 1.0
    """Std of the shape coefficients."""
    betas_clip: float = 2.0
    """Shape coefficients are clipped to +-this."""
    orientation: str = "uniform"
    """"uniform": global orientation uniform on SO(3); "palm_cone": the palm normal within
    `palm_cone_deg` of the direction to the camera, rolled by `roll_range_deg` about the view axis."""
    palm_cone_deg: float = 60.0
    """Half-angle of the palm cone (uniform on the spherical cap), degrees."""
    roll_range_deg: tuple[float, float] = (-180.0, 180.0)
    """"palm_cone" only: in-plane rotation, from fingers pointing up in the image (0)."""
    depth_range_m: tuple[float, float] = (0.3, 0.8)
    """Camera-frame depth of the keypoint centroid, metres."""
    image_offset: float = 0.4
    """Largest |X/Z| and |Y/Z| of the keypoint centroid (tan of the off-axis angle): hands away from
    the optical axis are seen in perspective, as in a full image."""

    # --- crop ---------------------------------------------------------------------------------
    crop_margin: float = HAND_MARGIN
    """FrankMocap's margin on each side, as a fraction of the squared box's side."""
    crop_center_jitter: float = 0.05
    """Largest shift of the crop centre per axis, fraction of the crop side (uniform)."""
    crop_scale_jitter: float = 0.05
    """Crop side times `exp(U(-j, j))`."""

    # --- appearance ---------------------------------------------------------------------------
    skin_tones_bgr: tuple[tuple[float, float, float], ...] = SKIN_TONES_BGR
    """Base skin colours, (B, G, R) in 0..1; one is drawn per sample."""
    skin_tone_noise: float = 0.06
    """Per-channel multiplicative noise on the skin colour, `1 + U(-n, n)`."""
    ambient_range: tuple[float, float] = (0.25, 0.6)
    """Ambient share of the intensity; Lambert gets the rest."""
    light_cone_deg: float = 70.0
    """The direction towards the light lies within this angle of the direction to the camera."""
    background_kinds: tuple[str, ...] = BACKGROUND_KINDS
    """Backgrounds drawn from, uniformly: smooth two-colour "gradient", colour "blobs" (an
    upsampled random colour grid with ellipses), "stripes" (blurred, random period and angle)."""
    background_bgr: tuple[int, int, int] | None = None
    """When set, every background is this flat (B, G, R) uint8 colour (tests, debugging)."""
    sensor_noise_std: tuple[float, float] = (0.0, 4.0)
    """Range of the per-sample std of Gaussian pixel noise, in 0..255 intensity levels."""
    supersample: int = 1
    """Render at `supersample x image_size` and average down (anti-aliasing; cost ~ its square)."""
    cull_back_faces: bool = True
    """Rasterise only the faces turned towards the camera (`render_hand`); half the work."""
    render_forearm: bool = True
    """Also render the forearm (the vertices nearest to the side's elbow, on the wrist's side of it),
    so that the arm leaves the crop instead of ending in the hand subset's open cut."""

    # --- annotations --------------------------------------------------------------------------
    visibility: str = "in_image"
    """"in_image" or "unoccluded" (see the module docstring)."""
    occlusion_radius_scale: float = 1.5
    """A keypoint is occluded when the surface in front of it is farther than `occlusion_radius_scale`
    times its rest radius plus `occlusion_slack_m` (see the module docstring)."""
    occlusion_slack_m: float = 0.003
    max_occluded_fraction: float = 0.75
    """A scene with more occluded keypoints than this (e.g. the hand hidden behind its own wrist) is
    redrawn (`draw_hand_scene`'s `attempt`), whatever `visibility` says: a detector would not box
    a hand it cannot see. 1 keeps every scene."""

    def __post_init__(self):
        for name in ("finger_mcp_flexion_deg", "finger_pip_flexion_deg", "finger_dip_flexion_deg",
                     "thumb_cmc_flexion_deg", "thumb_cmc_palmar_deg", "thumb_cmc_twist_deg",
                     "thumb_mcp_flexion_deg", "thumb_ip_flexion_deg", "roll_range_deg",
                     "wrist_flexion_deg", "wrist_deviation_deg"):
            _check_range(name, getattr(self, name), -180.0, 180.0)
        _check_range("spread_range", self.spread_range)
        _check_range("depth_range_m", self.depth_range_m, 1e-2)
        _check_range("ambient_range", self.ambient_range, 0.0, 1.0)
        _check_range("sensor_noise_std", self.sensor_noise_std, 0.0)
        if len(self.finger_spread_deg) != 4 or not all(0.0 <= s <= 90.0 for s in self.finger_spread_deg):
            raise ValueError(f"SyntheticHandConfig.finger_spread_deg must be 4 angles in [0, 90], "
                             f"got {self.finger_spread_deg!r}")
        for name in ("spread_flexion_damping", "closure_coupling", "max_occluded_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SyntheticHandConfig.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        for name in ("closure_noise", "joint_noise_deg", "betas_std", "betas_clip", "crop_center_jitter",
                     "crop_scale_jitter", "skin_tone_noise", "occlusion_radius_scale", "occlusion_slack_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"SyntheticHandConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.orientation not in ORIENTATION_MODES:
            raise ValueError(f"SyntheticHandConfig.orientation must be one of {ORIENTATION_MODES}, "
                             f"got {self.orientation!r}")
        if not 0.0 <= self.palm_cone_deg <= 180.0 or not 0.0 <= self.light_cone_deg < 90.0:
            raise ValueError("SyntheticHandConfig: palm_cone_deg must lie in [0, 180] and light_cone_deg "
                             f"in [0, 90), got {self.palm_cone_deg!r} and {self.light_cone_deg!r}")
        if not 0.0 <= self.max_forearm_towards_camera_deg <= 90.0:
            raise ValueError("SyntheticHandConfig.max_forearm_towards_camera_deg must lie in [0, 90], "
                             f"got {self.max_forearm_towards_camera_deg!r}")
        if not 0.0 <= self.image_offset <= 2.0:
            raise ValueError(f"SyntheticHandConfig.image_offset must lie in [0, 2], got {self.image_offset!r}")
        if not 0.0 <= self.crop_margin <= 2.0:
            raise ValueError(f"SyntheticHandConfig.crop_margin must lie in [0, 2], got {self.crop_margin!r}")
        if not self.skin_tones_bgr or any(len(t) != 3 or not all(0.0 <= c <= 1.0 for c in t)
                                          for t in self.skin_tones_bgr):
            raise ValueError("SyntheticHandConfig.skin_tones_bgr must be a non-empty list of (B, G, R) "
                             f"colours in 0..1, got {self.skin_tones_bgr!r}")
        if not self.background_kinds or any(k not in BACKGROUND_KINDS for k in self.background_kinds):
            raise ValueError(f"SyntheticHandConfig.background_kinds must name some of {BACKGROUND_KINDS}, "
                             f"got {self.background_kinds!r}")
        if self.background_bgr is not None and (
                len(self.background_bgr) != 3 or not all(int(c) == c and 0 <= c <= 255 for c in self.background_bgr)):
            raise ValueError(f"SyntheticHandConfig.background_bgr must be None or 3 integers in 0..255, "
                             f"got {self.background_bgr!r}")
        if int(self.supersample) != self.supersample or not 1 <= self.supersample <= 8:
            raise ValueError(f"SyntheticHandConfig.supersample must be an integer in 1..8, got {self.supersample!r}")
        if self.visibility not in VISIBILITY_MODES:
            raise ValueError(f"SyntheticHandConfig.visibility must be one of {VISIBILITY_MODES}, "
                             f"got {self.visibility!r}")


