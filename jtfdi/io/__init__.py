"""The I/O wing: the `Log` schema (NPZ, CSV) and readers of the logs robots write."""

from .log import Log, check_log, load_log, logs_equal

__all__ = ["Log", "check_log", "load_log", "logs_equal"]
