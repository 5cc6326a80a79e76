"""Errors that the command line reports as one line (exit code 2), never as a traceback."""

from __future__ import annotations


class FmocapError(Exception):
    """Base class: a problem with the user's input, explained in one line."""


class ModelFileError(FmocapError):
    """A body-model file is missing, unreadable, or has missing or mis-shaped keys."""


class UnsafePickleError(FmocapError):
    """A pickle names a global that the restricted unpickler does not admit."""


class CheckpointError(FmocapError):
    """A PyTorch checkpoint file is missing, unreadable, truncated, corrupt, or in an unknown format."""


class DatasetError(FmocapError):
    """A dataset folder or annotation file is missing, unreadable, or not in the dataset's official layout."""


class TrainingStateError(FmocapError):
    """A training checkpoint is missing, corrupt, or belongs to another configuration."""
