"""The I/O wing: the `Log` schema (NPZ, CSV), safe file writing, and readers of the logs robots write."""

from . import franka as franka  # registers load_log(path, format="franka")
from . import iiwa as iiwa  # registers load_log(path, format="iiwa")
from . import kinova  # registers load_log(path, format="kinova")
from . import rosbag as rosbag  # registers load_log(path, format="rosbag")
from .edit import add_tau_m_step, log_rows
from .files import (
    atomic_write,
    atomic_write_text,
    atomic_writer,
    check_output_path,
    exclusive_lock,
    lock_path,
)
from .log import Log, check_log, load_log, log_formats, logs_equal, register_format

__all__ = [
    "Log",
    "add_tau_m_step",
    "atomic_write",
    "atomic_write_text",
    "atomic_writer",
    "check_log",
    "check_output_path",
    "exclusive_lock",
    "franka",
    "iiwa",
    "kinova",
    "load_log",
    "lock_path",
    "log_formats",
    "log_rows",
    "logs_equal",
    "register_format",
    "rosbag",
]
