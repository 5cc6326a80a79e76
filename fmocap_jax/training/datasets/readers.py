"""Small readers shared by the dataset loaders: each failure is a one-line `DatasetError` naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ...errors import DatasetError
from ...files.safe_pickle import MALFORMED_PICKLE_ERRORS, safe_load_pickle

__all__ = ["dataset_index", "numeric_array", "read_image_bgr", "read_json", "read_pickle", "require_dir", "require_file"]


def require_dir(path: Path, what: str) -> Path:
    """`path` if it is a directory, else a `DatasetError` saying which `what` is missing."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{what}: no such folder {path}")
    return path


def require_file(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{what}: no such file {path}")
    return path


def read_image_bgr(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR; grey images are expanded to three channels."""
    path = require_file(path, "image")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: not a readable image")
    return image


def read_json(path: Path):
    path = require_file(path, "annotation")
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc.__class__.__name__}: {exc})") from None


def read_pickle(path: Path, encoding: str = "latin1"):
    """A dataset pickle through the restricted unpickler (no code runs; numpy arrays admitted)."""
    path = require_file(path, "annotation")
    try:
        return safe_load_pickle(path, encoding=encoding)
    except MALFORMED_PICKLE_ERRORS as exc:
        raise DatasetError(f"{path}: corrupt pickle ({exc.__class__.__name__}: {exc})") from None


def dataset_index(index, length: int, what: str) -> int:
    """`index` as a non-negative int below `length` (negative indices count from the end).

    Raises:
        TypeError: not an integer. IndexError: out of range (one line naming `what`).
    """
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise TypeError(f"{what} indices must be integers, got {type(index).__name__}")
    if not -length <= index < length:
        raise IndexError(f"{what}: index {index} out of range for {length} samples")
    return int(index) % length


def numeric_array(value, shape: tuple[int, ...], what: str, *, finite: bool = True) -> np.ndarray:
    """`value` as a float64 array of `shape`.

    Raises:
        DatasetError: `"{what} is not numeric"`, `"{what} must have shape ..."` or (with `finite`)
            `"{what} has non-finite values"`; `what` names the file and the field.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{what} is not numeric") from None
    if array.shape != tuple(shape):
        raise DatasetError(f"{what} must have shape {tuple(shape)}, got {array.shape}")
    if finite and not np.all(np.isfinite(array)):
        raise DatasetError(f"{what} has non-finite values")
    return array
