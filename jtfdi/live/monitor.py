"""The live monitor: both sides per sample, online classification, reaction, recorder and status."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import positive
from ..detection.calibration import Calibration
from ..detection.events import FaultEvent, settling_time
from ..detection.link.contacts import Contact
from ..detection.link.observer import LinkObserver, LinkStep
from ..detection.link.setup import LINK_GAIN, LINK_MODEL_ERROR
from ..detection.masks import GAP_PERIODS, STALE_HOLD, FlagHold
from ..detection.rotor.detector import Detector, Step
from ..exceptions import InputError
from ..io.files import check_output_path
from ..io.log import Log, joints_mismatch
from ..model.robot import Robot
from .adapter import split_calibration
from .online import Alarm, ContactTracker, rotor_alarm_kind
from .recorder import FlightRecorder
from .source import Sample, Source
from .status import SideStatus, side_status

Reaction = Callable[[Alarm], None]
_F64 = np.dtype(np.float64)
_isfinite = math.isfinite
_NEW, _SET = object.__new__, object.__setattr__


@dataclass(frozen=True, eq=False)
class MonitorStep:
    """What the monitor computed at one sample.

    Attributes:
        t: sample time [s].
        rotor: the rotor side's step, or None (it did not run: no `tau_m`, or turned off).
        link: the link side's step, or None (turned off).
        alarms: alarms raised at this sample.
        contact: the link episode that closed at this sample, or None.
        cost: wall-clock time the monitor spent on this sample (both sides, the
            classification, the reaction, the recorder) [s].
    """

    t: float
    rotor: Step | None
    link: LinkStep | None
    alarms: tuple[Alarm, ...]
    contact: Contact | None
    cost: float


@dataclass(frozen=True, eq=False)
class MonitorReport:
    """What a `Monitor.run` saw.

    Attributes:
        samples: samples taken.
        alarms: every alarm, in order.
        contacts: the link side's closed episodes (the last one `closed=False` if the
            source ended during it).
        events: the rotor side's events.
        recordings: the flight recorder's logs, one per alarm that triggered it.
        saved: the files they were written to (with `save_dir`).
        costs: (samples,) per-sample cost [s].
        overruns: samples whose cost exceeded the nominal period `dt`.
        gaps: `(before, after)` sample times [s] of each step longer than 1.5 `dt` (samples
            the source lost before they reached the monitor).
    """

    samples: int
    alarms: tuple[Alarm, ...]
    contacts: tuple[Contact, ...]
    events: tuple[FaultEvent, ...]
    recordings: tuple[Log, ...]
    saved: tuple[Path, ...]
    costs: np.ndarray
    overruns: int
    gaps: tuple[tuple[float, float], ...]


def _period(robot: Robot, dt: float | None, calibration: Any, rotor_cal: Any) -> float:
    """The monitor's nominal period [s]: `dt`, checked against a rotor calibration's, else the calibration's.

    Raises:
        InputError: no `dt` and no calibration, or a bad `dt`.
        CalibrationError: a rotor calibration of another period (as `diagnose`: its thresholds
            hold at their rate only).
    """
    if dt is None:
        if isinstance(calibration, Calibration):
            return calibration.dt  # the rotor part's period, else the link logs' shortest
        if rotor_cal is None:
            raise InputError("`dt` (the nominal sample period [s]) is required without a calibration")
        return float(rotor_cal.dt)
    period = positive(dt, "dt")
    if rotor_cal is not None:
        rotor_cal.check(robot, period)
    return period


class Monitor:
    """Runs the rotor side (`jtfdi.Detector`) and the link side (`LinkObserver`) on each sample as it arrives.

    Rotor side: the detector of the rotor calibration (`jtfdi.calibrate`), else the
    designed gains for `dt` and `noise_bound`; it runs on samples that carry `tau_m`.
    Link side: as `jtfdi.diagnose(..., link=...)` sets it up on a real log: gain
    `LINK_GAIN`, the sample's `qd` (else differences of `q` between fresh samples,
    held on repeated ones), with a link calibration (`jtfdi.calibrate`'s link part) its thresholds
    and the slow bias, else the guaranteed bound of `LINK_MODEL_ERROR` with
    `tau_J_noise = noise_bound`. Its contact episodes follow `find_contacts`
    (`ContactTracker`), so a replayed log gives the contacts `diagnose` gives.
    The source's per-sample flags (`Sample.stale_sample`, `Sample.repeated`; a
    `LogSource` carries the reader's) are honoured as `diagnose(honour_flags=True)`
    honours them on the log (`masks.FlagHold`, `masks.reader_flags`): on the rotor side
    a flagged joint (every joint at a repeated sample) is not tested at the sample nor
    for `STALE_HOLD` after it (`Detector.update(..., exclude=)`), on the link side a
    stale joint at its sample only; the observers run through.
    Alarms are classified online (`jtfdi.live.online`), passed to `on_alarm` in the
    loop's thread (keep it short: stop the motion, set a flag), and trigger the flight
    recorder, whose log (from `record` seconds before to `record_after` seconds after
    the alarm) is kept in `recordings` and, with `save_dir`, written there.

    Args:
        robot: the robot.
        dt: nominal sample period [s] (default: the calibration's; a rotor calibration
            learned at another period is refused, `CalibrationError`).
        calibration: a `jtfdi.Calibration` (`jtfdi.calibrate`: both its parts), a
            `LinkCalibration`, a pair, or None (`split_calibration`).
        noise_bound: bound of the unmodelled rotor-side torques [N m] (rotor side without
            calibration; the link side's guaranteed bound takes it as `tau_J_noise`).
        rotor: run the rotor side (on samples with `tau_m`); None (default): unless the
            calibration was learned from logs without `tau_m` (a `Calibration` without a
            rotor part: a Franka, an iiwa), as `jtfdi monitor` does.
        link: run the link side.
        on_alarm: the reaction, called with each `Alarm` as it is raised.
        record: seconds the flight recorder keeps [s] (0: no recorder).
        record_after: seconds after an alarm before its log is cut [s].
        save_dir: folder the recorder's logs are written to (`.npz`), or None.
        stale_after: wall-clock seconds without a sample after which a side is STALE [s].
        hold: a link episode closes after `hold` seconds without alarm [s].
        view: anything with `publish(q, joints)` (`LiveView`), given each sample's `q` and
            the joints whose fault or contact is active; it must return at once.
        detector_options: further `jtfdi.Detector` options (without a rotor calibration).
        honour_flags: honour the source's per-sample flags (above). Default True, as `diagnose`.
        missing: torque channels that carry no data, as a log's `metadata["missing_channels"]`
            (`{"tau_J": [joint names], "tau_m": [...]}`), or None. As `diagnose` treats a log
            with them: the link side never tests a joint without `tau_J`; the rotor side
            monitors the joints before the first joint with a missing channel
            (`Detector(monitored=)`) and does not run when that is the first joint (its
            status says so). A source that declares `missing_channels` (a `LogSource`, from
            its log) has them honoured at `run` when this is None.
        clock: the wall clock used for costs and staleness [s].

    Raises:
        InputError: bad options; no `dt` and no calibration.
        CalibrationError: a calibration of another robot, or a rotor part of another period.
    """

    def __init__(
        self,
        robot: Robot,
        *,
        dt: float | None = None,
        calibration: Any = None,
        noise_bound: float | None = None,
        rotor: bool | None = None,
        link: bool = True,
        on_alarm: Reaction | None = None,
        record: float = 5.0,
        record_after: float = 0.5,
        save_dir: str | Path | None = None,
        stale_after: float = 0.05,
        hold: float = 0.1,
        view: Any = None,
        detector_options: Mapping[str, Any] | None = None,
        honour_flags: bool = True,
        missing: Mapping[str, Any] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
        if rotor is None:
            rotor = not (isinstance(calibration, Calibration) and calibration.rotor is None)
        if not (rotor or link):
            raise InputError("`rotor` and `link` are both False: nothing to monitor")
        rotor_cal, link_cal = split_calibration(calibration)
        self.robot = robot
        self.dt = _period(robot, dt, calibration, rotor_cal)
        self.rotor_calibration = rotor_cal
        self.link_calibration = link_cal
        if on_alarm is not None and not callable(on_alarm):
            raise InputError(f"`on_alarm` must be callable, got {type(on_alarm).__name__}")
        self.on_alarm = on_alarm
        if view is not None and not callable(getattr(view, "publish", None)):
            raise InputError("`view` must have a `publish(q, joints)` method (e.g. jtfdi.live.LiveView)")
        self.view = view
        self.stale_after = positive(stale_after, "stale_after")
        self.record_after = positive(record_after, "record_after", zero=True)
        self.save_dir = None if save_dir is None else Path(save_dir)
        if self.save_dir is not None and not self.save_dir.is_dir():
            raise InputError(f"`save_dir` {str(self.save_dir)!r} is not a folder")
        self._clock = clock
        options = dict(detector_options or {})
        if rotor_cal is None:
            options.setdefault("dt", self.dt)
            options["noise_bound"] = noise_bound
        else:
            options["calibration"] = rotor_cal
        self._detector_options = options
        self._rotor_wanted = bool(rotor)
        self._rotor_blind: str | None = None  # why the rotor side cannot run (missing channels)
        self._link_missing: np.ndarray | None = None
        self.missing: dict[str, tuple[str, ...]] = {"tau_J": (), "tau_m": ()}
        self.detector: Detector | None = None
        if rotor:
            self.detector = Detector(robot, **options)
            self._rotor_hold = max(settling_time(self.detector.k, float(Li)) for Li in self.detector.L)
        self.link: LinkObserver | None = None
        self._link_velocity = "measured"  # the sample's qd when it has one, else differences
        # The rotor side's gap rule (`Detector.max_gap`), so that both sides restart at the same samples.
        max_gap = options.get("max_gap")
        if link:
            if link_cal is not None:
                # The observer the thresholds were learned for (its gain, velocity, bias and
                # links); a start "auto" (rest when the log starts at rest) needs the log's
                # first REST_TIME seconds, which a live source has not sent yet: "zero".
                self._link_velocity = link_cal.velocity
                self.link = LinkObserver(
                    robot,
                    link_cal.K,
                    velocity=link_cal.velocity,  # type: ignore[arg-type]
                    bias=link_cal.bias,
                    threshold=link_cal,
                    initial="zero" if link_cal.initial == "auto" else link_cal.initial,  # type: ignore[arg-type]
                    parameters=link_cal.parameters,
                    dt=self.dt,
                    max_gap=max_gap,
                )
            else:
                self.link = LinkObserver(
                    robot,
                    LINK_GAIN,
                    model_error=LINK_MODEL_ERROR,
                    tau_J_noise=float(noise_bound or 0.0),
                    dt=self.dt,
                    max_gap=max_gap,
                )
        self.recorder = (
            FlightRecorder(
                robot.name,
                robot.joint_names,
                self.dt,
                duration=record + record_after,
                metadata={} if noise_bound is None else {"noise_bound": noise_bound},
            )
            if positive(record, "record", zero=True) > 0
            else None
        )
        self.record = record
        self._contacts = ContactTracker(robot.joint_names, positive(hold, "hold", zero=True))
        self.honour_flags = bool(honour_flags)
        # The batch rule of each side (`diagnose`: `reader_flags` with and without hold and repeats).
        self._rotor_flags = FlagHold(robot.n, hold=STALE_HOLD, repeated=True)
        self._link_flags = FlagHold(robot.n, hold=0.0, repeated=False)
        self._savers: list[threading.Thread] = []
        self._shape = (robot.n,)
        # The detector's gap rule (its period is `dt`): a wrong stamp is recognised as it recognises one.
        self._max_gap = float(max_gap) if max_gap is not None else GAP_PERIODS * self.dt
        self._missing_given = missing is not None
        if missing is not None:
            self._declare_missing(missing)
        self.reset()

    def _declare_missing(self, missing: Mapping[str, Any]) -> None:
        """Take the torque channels that carry no data into both sides (`missing`, in the class docstring).

        Raises:
            InputError: not a mapping of "tau_J" / "tau_m" to lists of this robot's joint names.
        """
        names = self.robot.joint_names
        if not isinstance(missing, Mapping) or not set(missing) <= {"tau_J", "tau_m"}:
            raise InputError(
                f'`missing` must map "tau_J" and/or "tau_m" to lists of joint names, got {missing!r}'
            )
        masks = {}
        for signal in ("tau_J", "tau_m"):
            given = missing.get(signal) or ()
            if isinstance(given, str) or not all(isinstance(x, str) for x in given):
                raise InputError(f"`missing[{signal!r}]` must be a list of joint names, got {given!r}")
            unknown = [x for x in given if x not in names]
            if unknown:
                raise InputError(
                    f"`missing[{signal!r}]` names {', '.join(map(repr, unknown))}, which robot "
                    f"'{self.robot.name}' does not have ({', '.join(names)})"
                )
            masks[signal] = np.isin(np.array(names), list(given))
            self.missing[signal] = tuple(x for x in names if x in given)
        self._link_missing = masks["tau_J"] if masks["tau_J"].any() else None
        either = masks["tau_J"] | masks["tau_m"]
        if not (self._rotor_wanted and either.any()):
            return
        first = int(np.argmax(either))
        if first == 0:
            self.detector = None
            self._rotor_blind = (
                f"the torque channels of {', '.join(x for x, on in zip(names, either, strict=True) if on)} "
                f"are missing, among them the first joint's ({names[0]}): the rotor side cannot run"
            )
        else:
            self.detector = Detector(self.robot, **{**self._detector_options, "monitored": first})

    def __repr__(self) -> str:
        sides = ", ".join(s for s, on in (("rotor", self.detector), ("link", self.link)) if on is not None)
        return f"Monitor({self.robot.name!r}, dt={self.dt:g}, sides={sides})"

    def reset(self) -> None:
        """Forget the stream: the next sample starts both sides afresh."""
        n = self.robot.n
        self.alarms: list[Alarm] = []
        self.contacts: list[Contact] = []
        self.events: list[FaultEvent] = []
        self.recordings: list[Log] = []
        self.saved: list[Path] = []
        self.costs: list[float] = []
        self.samples = 0
        self.gaps: list[tuple[float, float]] = []
        self._t = -math.inf
        self._before_gap: float | None = None  # the sample before the latest gap, while it is the latest step
        self._wall = -math.inf
        self._fresh_lists: tuple[list[float], list[float]] = ([], [])  # q, tau_J of the latest fresh sample
        self._t_fresh = math.nan
        self._v = np.zeros(n)
        self._rotor_until = -math.inf
        self._rotor_joints: set[int] = set()
        self._rotor_last: Step | None = None
        self._rotor_ran = False
        self._link_last: LinkStep | None = None
        self._contact_alarm: int | None = None
        self._due: list[tuple[float, float, str]] = []  # (cut time, alarm time, kind) of pending recordings
        if self.detector is not None:
            self.detector.reset_pending = True
            self.detector.restarts.clear()
        if self.link is not None:
            self.link.reset()
        self._contacts.reset()
        self._rotor_flags.reset()
        self._link_flags.reset()

    # ---------------------------------------------------------------- per sample
    def _velocity(self, sample: Sample) -> np.ndarray:
        """The sample's `qd`, else the difference of `q` since the previous fresh sample (held on repeats)."""
        if sample.qd is not None and self._link_velocity != "difference":
            return sample.qd
        lists = (sample.q.tolist(), sample.tau_J.tolist())
        if self._t_fresh != self._t_fresh:  # NaN: the first sample
            self._fresh_lists, self._t_fresh = lists, sample.t
            return self._v
        # `masks.is_fresh` on lists (a tenth of `np.array_equal`'s cost per sample): list equality
        # compares the floats with `==` (new float objects, no identity shortcut), as numpy does.
        if lists == self._fresh_lists:
            return self._v  # a repeated sample (`masks.fresh`): hold the latest velocity
        h = sample.t - self._t_fresh
        q_fresh = self._fresh_lists[0]
        if type(sample.q) is np.ndarray and sample.q.shape == self._shape == (len(q_fresh),):
            # `(q - q_fresh) / h` element by element: the same IEEE operations as numpy's, fewer calls.
            self._v = np.array([(a - b) / h for a, b in zip(lists[0], q_fresh, strict=True)])
        else:  # not this robot's shape: numpy's rule (`LinkObserver.update` then refuses the sample)
            self._v = (np.asarray(sample.q) - np.asarray(q_fresh)) / h
        self._fresh_lists, self._t_fresh = lists, sample.t
        return self._v

    def _flags(self, sample: Sample) -> tuple[np.ndarray | None, np.ndarray | None]:
        """`(rotor, link)`: the (n,) joints each side does not test at this sample, None for none.

        The link side never tests a joint without a torque sensor reading (`missing`).
        """
        missing = self._link_missing
        if not self.honour_flags:
            return None, missing
        if sample.stale_sample is None and not sample.repeated:
            if sample.t > self._rotor_flags.latest:
                return None, missing  # the typical sample
            return self._rotor_flags.update(sample.t, None), missing  # within the hold of an earlier flag
        stale = self._stale(sample)
        link = self._link_flags.update(sample.t, stale, sample.repeated)
        if missing is not None:
            link = missing if link is None else link | missing
        return self._rotor_flags.update(sample.t, stale, sample.repeated), link

    def _stale(self, sample: Sample) -> np.ndarray | None:
        """The sample's `stale_sample` as (n,) bool, or None.

        Raises:
            InputError: not n flags.
        """
        if sample.stale_sample is None:
            return None
        stale = np.asarray(sample.stale_sample)
        if stale.shape != (self.robot.n,):
            raise InputError(f"sample `stale_sample` must have shape ({self.robot.n},), got {stale.shape}")
        return stale if stale.dtype == bool else stale != 0

    def _check_rotor(self, sample: Sample) -> None:
        """Refuse a `tau_m` or `qd` the detector would refuse, before the link side has taken the sample.

        Raises:
            InputError: not (n,) finite numbers.
        """
        tm, qd = sample.tau_m, sample.qd
        # The typical sample: float64 (n,) arrays whose sum is finite (about 1.5 us here).
        shape = self._shape
        if (
            isinstance(tm, np.ndarray)
            and tm.dtype is _F64
            and tm.shape == shape
            and _isfinite(sum(tm.tolist()))
        ):
            if qd is None:
                return
            if (
                isinstance(qd, np.ndarray)
                and qd.dtype is _F64
                and qd.shape == shape
                and _isfinite(sum(qd.tolist()))
            ):
                return
        for name, x in (("tau_m", tm), ("qd", qd)):
            if x is None:
                continue
            arr = np.asarray(x)
            if arr.shape != self._shape:
                raise InputError(f"sample `{name}` must have shape ({self.robot.n},), got {arr.shape}")
            if arr.dtype.kind not in "fiu" or not np.all(np.isfinite(arr)):
                raise InputError(f"sample `{name}` must be finite numbers, got {arr.tolist()!r}")

    def _link_update(self, sample: Sample) -> LinkStep:
        """The link side's step; a sample it refuses leaves the monitor's velocity state as it was."""
        assert self.link is not None
        saved = self._fresh_lists, self._t_fresh, self._v
        try:
            return self.link.update(sample.t, sample.q, self._velocity(sample), sample.tau_J)
        except Exception:
            self._fresh_lists, self._t_fresh, self._v = saved
            raise

    def _check_time(self, t: float) -> None:
        """Refuse a time that does not increase, unless the stream goes on before a wrong stamp.

        A sample stamped far in the future opens a gap; when the next one goes on after the
        sample before that gap, the stamp was wrong. As `Detector` does (its "time"
        restart), both sides restart there rather than refuse every later sample: the rotor
        side by the detector's own rule, the link side from zero (`LinkObserver.reset`, with
        its start-up window and its bias learnt again); `gaps` records it.

        Raises:
            InputError: a time that does not increase, not after a gap.
        """
        if t > self._t:
            self._before_gap = self._t if self.samples and t - self._t > self._max_gap else None
            return
        if self._before_gap is None or not t > self._before_gap:
            raise InputError(f"sample `t` must increase: got {t!r} after {self._t!r}")
        self.gaps.append((self._t, t))
        if self.link is not None:
            self.link.reset()
        self._t_fresh = math.nan  # the differenced velocity starts again
        self._before_gap = None

    def _raise(self, alarm: Alarm, out: list[Alarm]) -> None:
        self.alarms.append(alarm)
        out.append(alarm)
        if self.recorder is not None:
            self._due.append((alarm.t + self.record_after, alarm.t, alarm.kind))
        if self.on_alarm is not None:
            self.on_alarm(alarm)

    def step(self, sample: Sample) -> MonitorStep:
        """Take one sample: both sides, the classification, the reaction, the recorder, the view.

        Raises:
            InputError: a sample of the wrong shape, non-finite, or not after the previous one.
        """
        start = self._clock()
        t = sample.t
        if not self._t < t <= self._t + self._max_gap or self._before_gap is not None:
            self._check_time(t)
        if self.detector is not None and sample.tau_m is not None:
            self._check_rotor(sample)  # refused before either side (or the flags' hold) takes the sample
        names = self.robot.joint_names
        raised: list[Alarm] = []
        rotor_ex, link_ex = self._flags(sample)
        # Link side first: a rotor event at this sample is classified with the link side's latest state.
        lstep = closed = None
        link_open = False
        corrected = ratio = None
        if self.link is not None:
            lstep = self._link_update(sample)
            corrected, ratio = lstep.corrected, lstep.ratio  # computed with the step (compiled)
            alarm = lstep.alarm
            if link_ex is not None:  # as `diagnose`: their thresholds inf at this sample
                ratio = ratio.copy()  # the step's own stays as it was
                ratio[link_ex] = 0.0
                alarm = alarm & ~link_ex
            alarmed = True in alarm.tolist()  # `alarm.any()` for a fifth of its cost
            opened, closed = self._contacts.update(t, corrected, ratio, alarmed)
            if closed is not None:
                self.contacts.append(closed)
                self._contact_alarm = None
            link_open = self._contacts.is_open
            if opened:
                sig = tuple(int(j) for j in np.flatnonzero(ratio > 1))
                joint = sig[-1] if sig else None
                kind, revises = "contact", None
                for i in sorted(self._rotor_joints if t <= self._rotor_until else ()):
                    last = next((e for e in reversed(self.events) if e.joint == i), None)
                    if last is not None and ratio[i] > 1 and corrected[i] * last.amplitude < 0:
                        kind, joint = "torque_sensor", i
                text = ", ".join(f"{j} ({corrected[j]:+.3g} N m, {ratio[j]:.2f} x)" for j in sig)
                self._contact_alarm = len(self.alarms)
                self._raise(
                    Alarm(
                        t=t,
                        kind=kind,
                        side="link",
                        joint=joint,
                        joint_name=None if joint is None else names[joint],
                        joints=sig,
                        started=t,
                        revises=revises,
                        message=f"{t:.4f} s {kind}: link side above its thresholds on joints {text}",
                    ),
                    raised,
                )
            self._link_last = lstep
        rstep = None
        if self.detector is not None and sample.tau_m is not None:
            # The measured velocity, where the sample has one, starts the observer where it
            # restarts (after a gap) at v = qd: no false alarm from a gap while the arm moves.
            rstep = self.detector.update(t, sample.q, sample.tau_m, sample.tau_J, sample.qd, exclude=rotor_ex)
            self._rotor_ran = True
            if any(rstep.r.tolist()):  # `rstep.r.any()`, cheaper on n values
                self._rotor_until = t + self._rotor_hold
                self._rotor_joints |= {int(i) for i in np.flatnonzero(rstep.r)}
            elif t > self._rotor_until:
                self._rotor_joints = set()
            for ev in rstep.events:
                self.events.append(ev)
                zeros = np.zeros(self.robot.n)
                kind = rotor_alarm_kind(
                    ev,
                    link_open,
                    zeros if corrected is None else corrected,
                    zeros if ratio is None else ratio,
                )
                revises = self._contact_alarm if kind == "torque_sensor" else None
                self._raise(
                    Alarm(
                        t=t,
                        kind=kind,
                        side="rotor",
                        joint=ev.joint,
                        joint_name=ev.joint_name,
                        joints=tuple(int(i) for i in np.flatnonzero(rstep.r)),
                        started=ev.t,
                        revises=revises,
                        message=(
                            f"{t:.4f} s {kind}: rotor side isolates joint {ev.joint} ({ev.joint_name}), "
                            f"estimate {ev.amplitude:+.3g} N m"
                        ),
                    ),
                    raised,
                )
            self._rotor_last = rstep
        if self.recorder is not None:
            self.recorder.push(sample)
            while self._due and t >= self._due[0][0]:
                self._cut(*self._due.pop(0))
        if self.view is not None:
            active = set(self._rotor_joints) if t <= self._rotor_until else set()
            if link_open and lstep is not None and ratio is not None:
                over = np.flatnonzero(ratio > 1)
                if over.size:
                    active.add(int(over[-1]))
            self.view.publish(sample.q, active)
        if self.samples and t - self._t > 1.5 * self.dt:  # after both sides took it: none for a refused one
            self.gaps.append((self._t, t))
        self._t = t
        self._wall = self._clock()
        self.samples += 1
        cost = self._wall - start
        self.costs.append(cost)
        out = _NEW(MonitorStep)  # `MonitorStep(...)` without the frozen dataclass's per-field setattr
        fields = {"t": t, "rotor": rstep, "link": lstep, "alarms": tuple(raised), "contact": closed}
        fields["cost"] = cost
        _SET(out, "__dict__", fields)
        return out

    # ---------------------------------------------------------------- recorder
    def _cut(self, _end: float, at: float, kind: str) -> None:
        """Take the recorder's log for an alarm at `at` and, with `save_dir`, write it in a thread."""
        assert self.recorder is not None
        log = self.recorder.log(since=at - self.record, metadata={"alarm_time": at, "alarm_kind": kind})
        self.recordings.append(log)
        if self.save_dir is None:
            return
        path = check_output_path(self.save_dir / f"{self.robot.name}-{kind}-{at:.3f}s.npz")
        self.saved.append(path)
        saver = threading.Thread(target=log.save, args=(path,), name="jtfdi-recorder-save", daemon=True)
        saver.start()
        self._savers.append(saver)

    def finish(self) -> None:
        """End of the stream: close the open link episode, cut the pending recordings, wait for the saves."""
        last = self._contacts.finish()
        if last is not None:
            self.contacts.append(last)
        if self.recorder is not None and len(self.recorder) >= 2:
            while self._due:
                self._cut(*self._due.pop(0))
        for saver in self._savers:
            saver.join()
        self._savers.clear()

    def run(self, source: Source, *, limit: int | None = None) -> MonitorReport:
        """Monitor a source until it ends (or `limit` samples), then `finish`.

        Returns:
            The report of the run.
        """
        if not callable(getattr(source, "samples", None)):
            raise InputError(f"`source` must be a jtfdi.live.Source, got {type(source).__name__}")
        names = tuple(getattr(source, "joint_names", self.robot.joint_names))
        if names != self.robot.joint_names and sorted(names) == sorted(self.robot.joint_names):
            raise InputError(joints_mismatch(self.robot, names, "source"))  # the same joints, reordered
        if names != self.robot.joint_names:
            raise InputError(
                f"source joints {', '.join(names)} differ from robot '{self.robot.name}' joints "
                f"{', '.join(self.robot.joint_names)}"
            )
        declared = getattr(source, "missing_channels", None)
        if declared and not self._missing_given and not self.samples:
            self._declare_missing(declared)
            self.reset()
        for sample in source.samples():
            self.step(sample)
            if limit is not None and self.samples >= limit:
                break
        self.finish()
        return self.report()

    def report(self) -> MonitorReport:
        """The report of what was seen since the last `reset`."""
        costs = np.asarray(self.costs, dtype=float)
        return MonitorReport(
            samples=self.samples,
            alarms=tuple(self.alarms),
            contacts=tuple(self.contacts),
            events=tuple(self.events),
            recordings=tuple(self.recordings),
            saved=tuple(self.saved),
            costs=costs,
            overruns=int(np.count_nonzero(costs > self.dt)),
            gaps=tuple(self.gaps),
        )

    # ---------------------------------------------------------------- status
    def status(self) -> tuple[SideStatus, ...]:
        """The status of each side now (ROS diagnostics levels), one per side that runs."""
        age = self._clock() - self._wall if self.samples else math.inf
        t = self._t if self.samples else math.nan
        out = []
        if self._rotor_blind is not None:
            blind, after = self._rotor_blind, self.stale_after
            out.append(side_status("rotor", active=None, warming=blind, t=t, age=age, stale_after=after))
        if self.detector is not None:
            rstep = self._rotor_last
            if rstep is not None and t <= self._rotor_until:
                joints = ", ".join(str(i) for i in sorted(self._rotor_joints))
                active: str | None = f"rotor-side signature on joints {joints}"
            else:
                active = None
            warming = None
            if not self._rotor_ran and self.samples:
                warming = "no tau_m from the source: the rotor side cannot run"
            elif rstep is not None and rstep.restarted:
                warming = "the observer restarted at the latest sample (gap or absurd sample)"
            out.append(
                side_status(
                    "rotor", active=active, warming=warming, t=t, age=age, stale_after=self.stale_after
                )
            )
        if self.link is not None:
            lstep = self._link_last
            active = None
            if self._contacts.is_open:
                active = f"link-side episode open since {self._contacts.start:.4f} s"
            warming = None if lstep is None or lstep.ready else "starting up (not testing yet)"
            out.append(
                side_status(
                    "link", active=active, warming=warming, t=t, age=age, stale_after=self.stale_after
                )
            )
        return tuple(out)
