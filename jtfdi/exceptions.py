"""The exception hierarchy of jtfdi: one root, each subclass also a built-in."""

from __future__ import annotations


class JtfdiError(Exception):
    """Root of every error raised by jtfdi on purpose."""


class RobotFileError(JtfdiError, FileNotFoundError):
    """A robot description file (URDF, SRDF, rotor data) is missing."""


class RobotModelError(JtfdiError, ValueError):
    """A robot description cannot be turned into a serial-chain model.

    Raised for malformed XML, trees without a tip, unknown links or joints,
    joint types jtfdi does not support and unusable rotor data.
    """


class RotorDataError(RobotModelError):
    """Rotor inertias or gear ratios are missing or not physical."""


class InputError(JtfdiError, ValueError):
    """An argument has the wrong shape, a non-finite value or a bad range."""


class GainError(InputError):
    """Observer gains too low for the convergence condition of ERRATA section 4."""


class LinkIdentificationError(InputError):
    """The links' inertial parameters cannot be identified from the logs, or the fit is not physical."""


class CalibrationError(InputError):
    """A calibration cannot be learned or used: nothing to learn from, another robot or rate, a bad file."""


class SimulationError(JtfdiError, RuntimeError):
    """A simulation diverged or could not proceed."""


class LockError(JtfdiError, RuntimeError):
    """Another process holds the lock of a file jtfdi writes (a campaign CSV)."""


class LogError(JtfdiError, ValueError):
    """A log file or `Log` object is malformed or belongs to another robot."""


class ModelWarning(UserWarning):
    """The model departs from the paper's assumptions in a way the user should know."""


class OutputError(JtfdiError, OSError):
    """A file jtfdi writes could not be written (disk full, a file system that refuses it)."""


class ConcurrentUseError(JtfdiError, RuntimeError):
    """An object that holds one stream's state (a `Detector`) was fed from two threads at once."""
