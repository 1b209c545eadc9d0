"""One seam for the monitor's calibrations: the rotor side's, the link side's, or both in one object."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..detection.calibration import Calibration
from ..detection.link.thresholds import LinkCalibration
from ..exceptions import InputError


def split_calibration(calibration: Any) -> tuple[Calibration | None, LinkCalibration | None]:
    """`(rotor, link)` calibrations from what a user passes as `calibration=`.

    Accepted: None; a `jtfdi.Calibration` (`jtfdi.calibrate`: its rotor part, as the
    `Calibration` that `Detector` takes, when it has one, and its link part); a
    `LinkCalibration` (link side alone); a pair or list of a rotor-side `Calibration`
    and a `LinkCalibration`; or one object carrying both as attributes `rotor` and `link`
    (either may be None). This is the only place the monitor reads them.

    Raises:
        InputError: anything else, or two calibrations of one side.
    """
    if calibration is None:
        return None, None
    if isinstance(calibration, Calibration):
        return (calibration if calibration.rotor is not None else None), calibration.link
    if isinstance(calibration, LinkCalibration):
        return None, calibration
    if hasattr(calibration, "rotor") or hasattr(calibration, "link"):
        parts: Sequence[Any] = (getattr(calibration, "rotor", None), getattr(calibration, "link", None))
    elif isinstance(calibration, (tuple, list)):
        parts = calibration
    else:
        raise InputError(
            "`calibration` must be a jtfdi.Calibration, a LinkCalibration, a pair of them, or an object "
            f"with `rotor` and `link`; got {type(calibration).__name__}"
        )
    rotor: Calibration | None = None
    link: LinkCalibration | None = None
    for part in parts:
        if part is None:
            continue
        if isinstance(part, Calibration) and rotor is None:
            rotor = part
        elif isinstance(part, LinkCalibration) and link is None:
            link = part
        else:
            raise InputError(
                "`calibration` parts must be at most one jtfdi.Calibration and one LinkCalibration, "
                f"got {type(part).__name__} (or a second one of a side)"
            )
    return rotor, link
