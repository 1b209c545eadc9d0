"""Live wing: monitor a running robot sample by sample (sources, monitor, flight recorder, status, view).

    source = jtfdi.live.LogSource(log, speed=1.0)  # or FrankaSource(robot, ROBOT_IP, motion)
    monitor = jtfdi.live.Monitor(robot, dt=1e-3, calibration=cal, on_alarm=lambda a: source.stop())
    report = monitor.run(source)

The wing sits above `detection` and `views` (it runs the one and feeds the other)
and below `cli`.
"""

from __future__ import annotations

from .adapter import split_calibration
from .aligned import AlignedSource
from .franka import FrankaSource
from .monitor import Monitor, MonitorReport, MonitorStep
from .online import Alarm, ContactTracker
from .recorder import FlightRecorder
from .source import LogSource, Sample, Source, replay
from .status import Level, SideStatus
from .view import LiveView

__all__ = [
    "Alarm",
    "AlignedSource",
    "ContactTracker",
    "FlightRecorder",
    "FrankaSource",
    "Level",
    "LiveView",
    "LogSource",
    "Monitor",
    "MonitorReport",
    "MonitorStep",
    "Sample",
    "SideStatus",
    "Source",
    "replay",
    "split_calibration",
]
