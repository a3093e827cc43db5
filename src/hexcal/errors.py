"""Exceptions that reach the user as one clear line.

:class:`HexcalError` and its subclasses are *user* errors (bad input, impossible requests). The
CLI prints their message on one line and exits with status 1. Any other exception is a bug in
hexcal: the CLI prints a bug-report hint, writes the traceback to a log file and exits with 3.
A calibration whose fit-quality verdict is *failed* (:class:`CalibrationFailed`) exits with 4.
"""

from __future__ import annotations


class HexcalError(Exception):
    """A problem with the user's input or request, explained in one line."""


class InputFileError(HexcalError, ValueError):
    """A file could not be read: the message names the file and the line, column or key."""

    def __init__(self, path, problem: str, *, line: int | None = None, key: str | None = None):
        self.path, self.line, self.key, self.problem = str(path), line, key, problem
        where = self.path
        if line is not None:
            where += f":{line}"
        if key is not None:
            where += f": {key}"
        super().__init__(f"{where}: {problem}")


class ModelError(HexcalError):
    """The model contradicts itself (for example its strokes and its home pose); ``key`` names
    the model-file entry at fault, so a command that read the file can name the file too."""

    def __init__(self, problem: str, *, key: str):
        self.problem, self.key = problem, key
        super().__init__(f"{key}: {problem}")


class KinematicsError(HexcalError):
    """Forward kinematics failed for some poses, or a pose is out of reach."""


class IdentificationError(HexcalError):
    """The calibration cannot be carried out with the data given."""


class TooFewPoses(IdentificationError):
    """The data give fewer equations than the identifiable parameter combinations need; ``poses``
    is how many poses like them would do."""

    def __init__(self, message: str, *, poses: int):
        self.poses = poses
        super().__init__(message)


class CalibrationFailed(HexcalError):
    """The calibration ran, but its fit-quality verdict is *failed* (see :mod:`hexcal.quality`):
    the outputs are written, marked failed, and the controller path refuses them."""

    exit_code = 4
