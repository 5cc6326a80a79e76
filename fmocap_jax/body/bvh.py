"""BVH (Biovision hierarchy) export of a track's skeleton motion, and a reader for checking it.

`write_bvh` writes the 55 SMPL-X joints of a sequence of `SmplxParams` as one BVH skeleton:

- Hierarchy: the SMPL-X kinematic tree (`skeleton.PARENTS`), joints named by `skeleton.JOINT_NAMES`.
  BVH nests each joint inside its parent, so the file lists the joints depth-first (children in
  SMPL-X index order), not in SMPL-X order; look joints up by name. Each of the 15 leaves ends
  in an End Site that continues its bone by half the bone's length.
- Skeleton: each OFFSET is joint minus parent of the shaped rest joints (`body_model.rest_joints`)
  at the track's mean shape coefficients (betas and expression, which the joint regressor both
  sees). The root's OFFSET is zero and its position channels hold its absolute position, so that
  readers that add OFFSET to the position channels and readers that take them as absolute agree.
- Rotations: each joint's local rotation (`body_model.full_pose`, the mean hand included) as three
  Euler angles in degrees, by default in the order `Zrotation Xrotation Yrotation`. Channels are
  composed as BVH does: in the order listed, as matrices acting on column vectors, so
  `Zrotation Xrotation Yrotation` with values (z, x, y) means R = Rz(z) @ Rx(x) @ Ry(y). The
  angles are exact for every rotation, gimbal lock (middle angle at +-90 degrees) included, and
  each frame takes, of the two Euler solutions and their 360-degree turns, the one nearest the
  previous frame, so the curves are continuous for interpolating tools (angles may leave
  (-180, 180]).
- Units and frame: SMPL-X's frame (y up, +z front), which is BVH's convention; lengths in metres
  times `scale` (default 100: centimetres, what most BVH tools assume).

With these conventions the BVH joint positions are `(smplx_joints[:55] + translation) * scale`,
exactly but for the text's rounding (lengths to 1e-8 m at any scale, angles to 1e-6 degrees; about
3e-8 m on the joints in all).

`read_bvh` parses any BVH file (any channel order, several roots); `bvh_joint_positions` runs its
forward kinematics.
"""

from __future__ import annotations

import io
import math
import os
import re
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import skeleton
from ..files.atomic_files import atomic_write_text
from .body_model import SmplxModel, SmplxParams, full_pose, rest_joints
from ..errors import FmocapError
from ..geometry.rotation import axis_angle_to_matrix

__all__ = ["BvhFileError", "BvhMotion", "bvh_joint_positions", "read_bvh", "write_bvh"]

ROTATION_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
"""Euler orders `write_bvh` can write (the letters of the rotation channels, in file order)."""

_AXES = "XYZ"
_POSITION_CHANNELS = tuple(f"{a}position" for a in _AXES)
_ROTATION_CHANNELS = tuple(f"{a}rotation" for a in _AXES)
_CANONICAL_CHANNELS = {name.lower(): name for name in _POSITION_CHANNELS + _ROTATION_CHANNELS}
_GIMBAL_LOCK_COS = 1e-10
"""Below this cosine of the middle angle the first angle is set to 0 and the last takes it all
(the rotation is still reproduced, to ~1e-10 rad)."""
_LENGTH_RESOLUTION_DIGITS = 8
"""Lengths are written with enough decimals for 1e-8 m at any scale (6 in centimetres)."""
_ANGLE_FORMAT = "%.6f"
"""Angles in degrees, to 1e-6 degrees (2e-8 rad)."""
_END_SITE_FRACTION = 0.5
"""A leaf's End Site continues its incoming bone by this fraction of the bone's length."""


class BvhFileError(FmocapError):
    """A BVH file is missing, unreadable or malformed; the one-line message names the file."""


class BvhMotion(NamedTuple):
    """A parsed BVH file. J joints in file order (End Sites are not joints), C channels in all.

    Lengths are in the file's units; angles in the motion are in degrees.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    """Parent of each joint in file order; -1 for a root. Parents come before their children."""
    offsets: np.ndarray
    """(J, 3) float64 OFFSET of each joint in its parent's frame."""
    channels: tuple[tuple[str, ...], ...]
    """Each joint's channel names (canonical case, e.g. "Xposition", "Zrotation"), in file order."""
    frame_time: float
    """Seconds per frame."""
    motion: np.ndarray
    """(T, C) float64 channel values, one row per frame, joints' channels concatenated in file order."""


# ----------------------------------------------------------------------------------------------
# Writing


def write_bvh(
    path: str | os.PathLike,
    model: SmplxModel,
    params: SmplxParams,
    fps: float,
    translation: np.ndarray | None = None,
    *,
    scale: float = 100.0,
    rotation_order: str = "ZXY",
) -> None:
    """Writes the skeleton motion of a track of T frames as a BVH file (atomically).

    Args:
      path: destination file; its directory must exist.
      model: the SMPL-X model the parameters belong to (its rest joints and mean hand are used).
      params: the track, every field with a leading frame axis T: global_orient (T, 3), body_pose
        (T, 21, 3), jaw/leye/reye_pose (T, 3), left/right_hand_pose (T, 15, 3) (offsets from the
        mean hand unless the model has `flat_hand_mean`), axis-angle radians; betas (T, B) or (B,)
        and expression (T, E) or (E,), averaged over frames for the one skeleton a BVH file has.
      fps: frames per second (> 0); the file's Frame Time is 1 / fps.
      translation: (T, 3) root translation in metres, model frame, added to the pelvis (SMPL-X's
        `transl`); None for zeros.
      scale: file units per metre (100: centimetres, 1: metres).
      rotation_order: the Euler order written, one of `ROTATION_ORDERS`.

    Raises:
      ValueError: on inconsistent shapes, non-finite values, fps or scale not > 0, or an unknown
        rotation order (one-line messages).
      OutputWriteError: if the file cannot be written.
    """
    fps, scale = _positive("fps", fps), _positive("scale", scale)
    order = rotation_order.upper() if isinstance(rotation_order, str) else rotation_order
    if order not in ROTATION_ORDERS:
        raise ValueError(f"rotation_order must be one of {', '.join(ROTATION_ORDERS)}, got {rotation_order!r}")
    num_frames = _check_track(model, params)
    if translation is None:
        translation = np.zeros((num_frames, 3))
    translation = np.asarray(translation, dtype=np.float64)
    if translation.shape != (num_frames, 3) or not np.isfinite(translation).all():
        raise ValueError(f"translation must be a finite ({num_frames}, 3) array, got shape {translation.shape}")

    coeffs = np.concatenate([_frame_mean(params.betas), _frame_mean(params.expression)])
    rest = np.asarray(rest_joints(model, jnp.asarray(coeffs, model.J_template.dtype)), dtype=np.float64)
    offsets = rest - rest[np.maximum(np.asarray(skeleton.PARENTS), 0)]  # the root's is zero
    rotmats = _local_rotations(model, params._replace(betas=None, expression=None))
    angles = _continuous_euler_degrees(np.asarray(rotmats, dtype=np.float64), order)  # (T, 55, 3)

    dfs = _depth_first_order(skeleton.PARENTS)
    motion = np.concatenate([(rest[0] + translation) * scale, angles[:, dfs].reshape(num_frames, -1)], axis=1)
    length_format = f"%.{max(0, math.ceil(_LENGTH_RESOLUTION_DIGITS - math.log10(scale)))}f"
    lines = ["HIERARCHY"]
    _hierarchy_lines(lines, 0, 0, offsets * scale, order, length_format)
    lines += ["MOTION", f"Frames: {num_frames}", f"Frame Time: {1.0 / fps:.10g}"]
    buffer = io.StringIO()
    np.savetxt(buffer, motion, fmt=[length_format] * 3 + [_ANGLE_FORMAT] * (motion.shape[1] - 3), delimiter=" ")
    atomic_write_text(path, "\n".join(lines) + "\n" + buffer.getvalue())


def _positive(name: str, value) -> float:
    """`value` as a float, or ValueError unless it is a finite number > 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return number


def _check_track(model: SmplxModel, params: SmplxParams) -> int:
    """The number of frames T of a track, after checking every field's shape and finiteness."""
    if not isinstance(params, SmplxParams):
        raise ValueError(f"params must be SmplxParams, got {type(params).__name__}")
    global_orient = np.asarray(params.global_orient)
    if global_orient.ndim != 2 or global_orient.shape[1] != 3 or global_orient.shape[0] < 1:
        raise ValueError(f"params.global_orient must be (T, 3) with T >= 1, got shape {global_orient.shape}")
    num_frames = global_orient.shape[0]
    per_frame = {"global_orient": (3,), "body_pose": (21, 3), "jaw_pose": (3,), "leye_pose": (3,),
                 "reye_pose": (3,), "left_hand_pose": (15, 3), "right_hand_pose": (15, 3)}
    shape_sizes = {"betas": model.num_betas, "expression": model.num_expression}
    for name, value in params._asdict().items():
        value = np.asarray(value)
        if name in per_frame:
            allowed = [(num_frames, *per_frame[name])]
        else:
            allowed = [(num_frames, shape_sizes[name]), (shape_sizes[name],)]
        if value.shape not in allowed:
            raise ValueError(f"params.{name} must have shape {' or '.join(map(str, allowed))} "
                             f"(T = {num_frames} frames), got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"params.{name} has non-finite values")
    return num_frames


@jax.jit
def _local_rotations(model: SmplxModel, poses: SmplxParams) -> jax.Array:
    """(T, 55, 3, 3) local joint rotations of a track's pose fields (`full_pose` of each frame)."""
    pose_axes = SmplxParams(0, 0, 0, 0, 0, 0, 0, None, None)
    full = jax.vmap(full_pose, in_axes=(None, pose_axes))(model, poses)
    return jax.vmap(jax.vmap(axis_angle_to_matrix))(full)


def _frame_mean(values) -> np.ndarray:
    """The mean over frames of a (T, N) array, or a (N,) array unchanged, as float64."""
    values = np.asarray(values, dtype=np.float64)
    return values.mean(axis=0) if values.ndim == 2 else values


def _depth_first_order(parents: tuple[int, ...]) -> list[int]:
    """Joints in the order a BVH file nests them: depth-first from the root, children by index."""
    order, stack = [], [0]
    while stack:
        joint = stack.pop()
        order.append(joint)
        stack += reversed([j for j, p in enumerate(parents) if p == joint])
    return order


def _hierarchy_lines(
    lines: list[str], joint: int, depth: int, offsets: np.ndarray, order: str, length_format: str
) -> None:
    """Appends the HIERARCHY block of `joint` and its subtree (offsets already in file units)."""
    pad = "\t" * depth
    rotations = " ".join(f"{axis}rotation" for axis in order)
    if joint == 0:
        head, channels = "ROOT", f"CHANNELS 6 Xposition Yposition Zposition {rotations}"
    else:
        head, channels = "JOINT", f"CHANNELS 3 {rotations}"
    lines += [f"{pad}{head} {skeleton.JOINT_NAMES[joint]}", f"{pad}{{",
              f"{pad}\tOFFSET {_vector(offsets[joint], length_format)}", f"{pad}\t{channels}"]
    children = [j for j, p in enumerate(skeleton.PARENTS) if p == joint]
    for child in children:
        _hierarchy_lines(lines, child, depth + 1, offsets, order, length_format)
    if not children:
        lines += [f"{pad}\tEnd Site", f"{pad}\t{{",
                  f"{pad}\t\tOFFSET {_vector(_END_SITE_FRACTION * offsets[joint], length_format)}", f"{pad}\t}}"]
    lines.append(f"{pad}}}")


def _vector(v: np.ndarray, number_format: str) -> str:
    return " ".join(number_format % x for x in v)


# ----------------------------------------------------------------------------------------------
# Rotations: elementary rotations and Euler angles (radians inside, degrees in the file)


def _axis_rotations(axis: int, angles: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by `angles` (radians, shape (...)) about axis 0 (x), 1 (y) or 2 (z)."""
    p, q = (axis + 1) % 3, (axis + 2) % 3
    cos, sin = np.cos(angles), np.sin(angles)
    m = np.zeros(angles.shape + (3, 3))
    m[..., axis, axis] = 1.0
    m[..., p, p] = cos
    m[..., q, q] = cos
    m[..., p, q] = -sin
    m[..., q, p] = sin
    return m


def _matrix_to_euler(rotmats: np.ndarray, order: str) -> np.ndarray:
    """Euler angles (..., 3), radians, with R = R_i(a) @ R_j(b) @ R_k(c) for order "ijk".

    Exact (to float64 rounding) for every rotation: a comes from R's k-th column, then b and c from
    R_i(a)^T @ R = R_j(b) @ R_k(c), so the three always compose back to R even where a alone is
    ill-determined. In gimbal lock (cos b ~ 0) a is set to 0 and c takes the whole remaining turn.
    b lies in [-pi/2, pi/2] unless a was set to 0.
    """
    i, j, k = (_AXES.index(axis) for axis in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    cos_b = np.hypot(rotmats[..., j, k], rotmats[..., k, k])
    a = np.where(cos_b < _GIMBAL_LOCK_COS, 0.0, np.arctan2(-sign * rotmats[..., j, k], rotmats[..., k, k]))
    rest = np.swapaxes(_axis_rotations(i, a), -1, -2) @ rotmats
    b = np.arctan2(sign * rest[..., i, k], rest[..., k, k])
    c = np.arctan2(sign * rest[..., j, i], rest[..., j, j])
    return np.stack([a, b, c], axis=-1)


def _continuous_euler_degrees(rotmats: np.ndarray, order: str) -> np.ndarray:
    """(T, J, 3) Euler angles in degrees of (T, J, 3, 3) rotations, continuous over frames.

    Frame 0 takes the principal solution; every later frame, per joint, the one of the two
    solutions (a, b, c) and (a + 180, 180 - b, c + 180), each shifted by whole turns, nearest
    (sum of absolute differences) to the previous frame's angles.
    """
    principal = np.degrees(_matrix_to_euler(rotmats, order))
    alternate = principal + np.array([180.0, 0.0, 180.0])
    alternate[..., 1] = 180.0 - principal[..., 1]
    result = np.empty_like(principal)
    result[0] = principal[0]
    for t in range(1, len(principal)):
        candidates = np.stack([principal[t], alternate[t]])  # (2, J, 3)
        candidates -= 360.0 * np.round((candidates - result[t - 1]) / 360.0)
        best = np.abs(candidates - result[t - 1]).sum(axis=-1).argmin(axis=0)  # (J,)
        result[t] = np.take_along_axis(candidates, best[None, :, None], axis=0)[0]
    return result


# ----------------------------------------------------------------------------------------------
# Reading


def read_bvh(path: str | os.PathLike) -> BvhMotion:
    """Parses a BVH file: hierarchy (ROOT / JOINT / End Site blocks) and motion.

    Accepts any channel names and order (case-insensitive), several roots, and any whitespace
    layout of the motion values. End Site offsets are checked but not kept.

    Raises:
      BvhFileError: one line naming the file (and the line, for hierarchy errors) if the file
        cannot be read or is not a well-formed BVH file with finite values.
    """
    name = os.fspath(path)
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")
    except OSError as err:
        raise BvhFileError(f"cannot read BVH file {name!r}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise BvhFileError(f"malformed BVH file {name!r}: not a UTF-8 text file") from None
    try:
        return _parse(text)
    except _ParseError as err:
        raise BvhFileError(f"malformed BVH file {name!r}: {err}") from None


class _ParseError(Exception):
    """A parse failure; `read_bvh` adds the file name."""


class _Tokens:
    """Whitespace-separated tokens of the hierarchy, with their line numbers, read front to back."""

    def __init__(self, text: str):
        self._items = [(token, number) for number, line in enumerate(text.splitlines(), 1)
                       for token in line.split()]
        self._pos = 0
        self.line = 0  # of the token read last

    def more(self) -> bool:
        return self._pos < len(self._items)

    def next(self, what: str) -> str:
        if not self.more():
            raise _ParseError(f"unexpected end of the hierarchy, expected {what}")
        token, self.line = self._items[self._pos]
        self._pos += 1
        return token

    def expect(self, keyword: str) -> None:
        token = self.next(repr(keyword))
        if token.upper() != keyword.upper():
            raise _ParseError(f"line {self.line}: expected {keyword!r}, got {token!r}")

    def number(self, what: str) -> float:
        token = self.next(what)
        try:
            value = float(token)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise _ParseError(f"line {self.line}: expected a finite number ({what}), got {token!r}")
        return value

    def offset(self) -> list[float]:
        self.expect("OFFSET")
        return [self.number("OFFSET value") for _ in range(3)]


_MOTION_LINE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)
_MOTION_HEADER = re.compile(r"\s*Frames:\s*(\S+)\s+Frame\s+Time:\s*(\S+)", re.IGNORECASE)


def _parse(text: str) -> BvhMotion:
    """BvhMotion of a BVH file's text, or _ParseError."""
    split = _MOTION_LINE.search(text)
    if split is None:
        raise _ParseError("no MOTION section")
    tokens = _Tokens(text[: split.start()])
    if not tokens.more():
        raise _ParseError("no HIERARCHY section")
    tokens.expect("HIERARCHY")
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []  # the open joint blocks, innermost last
    while tokens.more() or stack:
        keyword = tokens.next("'}'" if stack else "'ROOT'")
        upper = keyword.upper()
        if upper == ("JOINT" if stack else "ROOT"):
            names.append(tokens.next("a joint name"))
            parents.append(stack[-1] if stack else -1)
            tokens.expect("{")
            offsets.append(tokens.offset())
            channels.append(_channels(tokens))
            stack.append(len(names) - 1)
        elif upper == "END" and stack:
            tokens.expect("Site")
            tokens.expect("{")
            tokens.offset()
            tokens.expect("}")
        elif upper == "}" and stack:
            stack.pop()
        else:
            expected = "'JOINT', 'End Site' or '}'" if stack else "'ROOT'"
            raise _ParseError(f"line {tokens.line}: expected {expected}, got {keyword!r}")
    if not names:
        raise _ParseError("the hierarchy has no joints")

    header = _MOTION_HEADER.match(text, split.end())
    if header is None:
        raise _ParseError("expected 'Frames: <n>' and 'Frame Time: <seconds>' after MOTION")
    try:
        num_frames, frame_time = int(header.group(1)), float(header.group(2))
    except ValueError:
        raise _ParseError(f"bad frame count or frame time: {header.group(1)!r}, {header.group(2)!r}") from None
    if num_frames < 0 or not (math.isfinite(frame_time) and frame_time > 0):
        raise _ParseError(f"frame count must be >= 0 and frame time > 0, got {num_frames}, {frame_time}")
    num_channels = sum(len(c) for c in channels)
    try:
        values = np.array(text[header.end():].split(), dtype=np.float64)
    except ValueError:
        raise _ParseError("the motion data holds something that is not a number") from None
    if values.size != num_frames * num_channels:
        raise _ParseError(f"expected {num_frames} frames x {num_channels} channels = "
                          f"{num_frames * num_channels} motion values, found {values.size}")
    if not np.isfinite(values).all():
        raise _ParseError("the motion data has non-finite values")
    return BvhMotion(tuple(names), tuple(parents), np.array(offsets, dtype=np.float64).reshape(-1, 3),
                     tuple(channels), frame_time, values.reshape(num_frames, num_channels))


def _channels(tokens: _Tokens) -> tuple[str, ...]:
    """The channel names after CHANNELS <n>, in canonical case."""
    tokens.expect("CHANNELS")
    count = tokens.next("a channel count")
    if not (count.isdigit() and int(count) <= 6):
        raise _ParseError(f"line {tokens.line}: expected a channel count 0-6, got {count!r}")
    names = []
    for _ in range(int(count)):
        token = tokens.next("a channel name")
        if token.lower() not in _CANONICAL_CHANNELS:
            raise _ParseError(f"line {tokens.line}: unknown channel {token!r}")
        names.append(_CANONICAL_CHANNELS[token.lower()])
    return tuple(names)


# ----------------------------------------------------------------------------------------------
# Forward kinematics


def bvh_joint_positions(motion: BvhMotion) -> np.ndarray:
    """(T, J, 3) world positions of the joints of a parsed BVH, in the file's units, file order.

    Each joint's local transform is a translation by OFFSET plus its position channels, then the
    product of its rotation channels in the order listed (column vectors, degrees): for channels
    `Zrotation Xrotation Yrotation`, R = Rz @ Rx @ Ry. Joint j's world position is its parent's
    position plus the parent's world rotation applied to joint j's local translation.
    """
    num_frames = motion.motion.shape[0]
    num_channels = sum(len(c) for c in motion.channels)
    if motion.motion.ndim != 2 or motion.motion.shape[1] != num_channels:
        raise ValueError(f"motion must be (T, {num_channels}), got {motion.motion.shape}")
    world_rot = np.empty((len(motion.joint_names), num_frames, 3, 3))
    world_pos = np.empty((len(motion.joint_names), num_frames, 3))
    column = 0
    for joint, (parent, names) in enumerate(zip(motion.parents, motion.channels)):
        if parent >= joint:
            raise ValueError(f"joint {joint}'s parent {parent} does not come before it")
        local_rot = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        local_pos = np.broadcast_to(motion.offsets[joint], (num_frames, 3)).copy()
        for name in names:
            values = motion.motion[:, column]
            column += 1
            axis = _AXES.index(name[0])
            if name in _POSITION_CHANNELS:
                local_pos[:, axis] += values
            else:
                local_rot = local_rot @ _axis_rotations(axis, np.radians(values))
        if parent < 0:
            world_rot[joint], world_pos[joint] = local_rot, local_pos
        else:
            world_rot[joint] = world_rot[parent] @ local_rot
            world_pos[joint] = world_pos[parent] + (world_rot[parent] @ local_pos[:, :, None])[:, :, 0]
    return np.swapaxes(world_pos, 0, 1)
