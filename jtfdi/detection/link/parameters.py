"""The links' inertial parameters and the torque sensors' offsets from fault-free logs (`identify_link`).

The link side of the torque sensors obeys (`jtfdi.detection.link`, eq. (L))

    tau_J = M(q) qdd + C(q, qd) qd + g(q) - J d/dt(T(q) qd) - tau_ext + o

with `M, C, g` the dynamics of the links with the rotors folded in
(`jtfdi.model.dynamics.rotor_model`) and `o` (n,) the sensors' constant offsets.
The rigid-body part is linear in the 10 dynamic parameters of each link
(Pinocchio's `computeJointTorqueRegressor`: `rnea = Y(q, qd, qdd) theta +
armature qdd`), the rotor part is known (the robot's rotor data), so on a
fault-free log (`tau_ext = 0`)

    tau_J - armature qdd + J d/dt(T qd) = Y theta + o.

Not every direction of `theta` moves a joint torque (e.g. a link's inertia about
its own axis and its parent's add up): only the row space of the stacked
regressor, the *base parameters*, can be learnt. `identify_link` fits them and
holds every other direction at the URDF's value: with `A = [Y, I]` and the unknowns
scaled by their typical sizes (`prior_scale`: a link's mass `m`, `m L`, `m L^2` with
`L` = 0.1 m, 1 N m for an offset), `x = x_nom + pinv(A) (y - A x_nom)`, the
pseudo-inverse cut at `rcond` (singular values below `rcond` times the largest are
unidentified directions).
Each joint's rows are weighted by the inverse of its residual RMS of a first,
unweighted fit (two-step weighted least squares), so a 100 N m shoulder does not
drown a 1 N m wrist.

`q` is differentiated twice by a non-causal Savitzky-Golay filter (cubic,
`window` long) in each stretch between gaps and plan resets (`extra["gap"]`,
`extra["restart"]`, steps longer than 3 periods); half a window at each end of a
stretch, the log's `extra["stale"]` rows and `exclude` are left out. That is for
the fit only: the observers stay causal.

Physical consistency of each link (mass > 0, rotational inertia about the centre
of mass positive definite, principal moments satisfying the triangle
inequality) is checked on the identified link parameters (the rotors' folded-in
inertias are not part of them). When it fails, `physical=` decides: `"refuse"`
raises `LinkIdentificationError` naming the links, `"report"` (default) returns the
fit with `consistent=False` and `problems` and warns (the torques it predicts, hence
`M`, `C` and `g` along any motion, depend on the base parameters only, which are
fitted, so the link-side observer can use it), `"shrink"` pulls the fit toward the
URDF (ridge `lambda ||x - x_nom||^2` in the scaled coordinates, the smallest
`lambda` found by bisection that makes every link consistent) and says how far
(`shrinkage`).

Fit statistics are taken on held-out samples: the log is cut into blocks of
`block` seconds and every `round(1 / holdout)`-th block is kept out of the fit.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pinocchio as pin
from scipy.signal import lfilter, savgol_filter

from ..._checks import integer, positive
from ...exceptions import InputError, LinkIdentificationError, ModelWarning
from ...io.log import stretches
from ...model.dynamics import rotor_model
from ...model.robot import Robot

Physical = Literal["shrink", "report", "refuse"]
PHYSICAL: tuple[str, ...] = ("shrink", "report", "refuse")
#: Names of the 10 dynamic parameters of a link, Pinocchio's order (`Inertia.toDynamicParameters`).
PARAMETER_NAMES = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")
#: Steps longer than this many sample periods cut a log into stretches.
GAP_PERIODS = 3.0


@dataclass(frozen=True, eq=False)
class LinkFit:
    """How well the identified model predicts the link-side torque (`identify_link`).

    Attributes:
        samples: samples the parameters were fitted on.
        held_out: samples kept out of the fit, on which the RMS below are taken.
        rms_nominal: (n,) RMS of `tau_J` minus the URDF's prediction (offsets 0) on the
            held-out samples [N m].
        rms_identified: (n,) the same with the identified parameters and offsets [N m].
        rms_fit: (n,) RMS of the identified model's residual on the fitted samples [N m].
        rank: number of identified directions (base parameters and offsets).
        unknowns: number of unknowns (10 per link plus one offset per joint).
        condition: ratio of the largest to the smallest kept singular value of the
            scaled regressor [-].
    """

    samples: int
    held_out: int
    rms_nominal: np.ndarray
    rms_identified: np.ndarray
    rms_fit: np.ndarray
    rank: int
    unknowns: int
    condition: float


@dataclass(frozen=True, eq=False)
class LinkParameters:
    """Identified inertial parameters of the links and offsets of the torque sensors.

    Attributes:
        robot: robot name.
        joint_names: (n,) joint names.
        parameters: (n, 10) dynamic parameters of link i (the link joint i moves), in joint
            i's frame, Pinocchio's order `PARAMETER_NAMES` [kg, kg m, kg m^2].
        nominal: (n, 10) the URDF's values, same layout.
        offsets: (n,) torque sensor offsets: the sensors read the link torque plus these [N m].
        fit: the fit statistics (held-out samples).
        consistent: whether every link is physically consistent.
        problems: what is not (empty when consistent), one line per link.
        shrinkage: the ridge weight `lambda` (relative to the largest squared singular
            value) that made the fit consistent (`physical="shrink"`), 0 if none was needed.
        method: how the fit was made (one line).
    """

    robot: str
    joint_names: tuple[str, ...]
    parameters: np.ndarray
    nominal: np.ndarray
    offsets: np.ndarray
    fit: LinkFit
    consistent: bool
    problems: tuple[str, ...] = ()
    shrinkage: float = 0.0
    method: str = ""

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    def _check_model(self, model: pin.Model) -> None:
        if not isinstance(model, pin.Model) or model.nv != self.n or model.njoints != self.n + 1:
            raise InputError(
                f"`model` must be a pinocchio.Model of the {self.n} joints identified, got {model!r}"
            )

    def _check_masses(self) -> None:
        # A body of zero mass has no centre of mass for Pinocchio's Inertia; any other value,
        # negative included, gives the fitted (linear) torques.
        for i in range(self.n):
            if not abs(self.parameters[i, 0]) > 1e-9:
                raise LinkIdentificationError(
                    f"link of joint {self.joint_names[i]} has mass {self.parameters[i, 0]:.4g} kg: a model "
                    f"cannot hold a zero mass (identify with physical='shrink')"
                )

    def apply(self, model: pin.Model) -> pin.Model:
        """A copy of `model` (the links of the robot, e.g. `robot.model`) with the identified inertias.

        Args:
            model: Pinocchio model of the robot's chain (n joints, as `robot.model`).

        Returns:
            The copy; its RNEA gives the identified links' dynamics (without rotors). A fit that
            is not physical (`consistent` False) gives its torques all the same: Pinocchio's
            algorithms are linear in the inertias, they do not check them.

        Raises:
            InputError: another chain.
            LinkIdentificationError: a link of zero mass.
        """
        self._check_model(model)
        self._check_masses()
        out = pin.Model(model)
        for i, values in enumerate(self.parameters):
            out.inertias[i + 1] = _raw_inertia(values)
        return out

    def observer_model(self, robot: Robot) -> pin.Model:
        """The link-side observer's model: `rotor_model(robot, "exact")` with the identified links.

        The rotors' folded-in inertias (known from the rotor data) are added to the
        identified link parameters, as in the fit.

        Raises:
            InputError: another robot.
            LinkIdentificationError: a link of zero mass.
        """
        if robot.joint_names != self.joint_names:
            raise InputError(
                f"these parameters are of joints {', '.join(self.joint_names)}, robot '{robot.name}' has "
                f"{', '.join(robot.joint_names)}"
            )
        self._check_masses()
        folded = rotor_model(robot, "exact")
        added = _parameters(folded) - _parameters(robot.model)
        out = pin.Model(folded)
        for i, values in enumerate(self.parameters + added):
            out.inertias[i + 1] = _raw_inertia(values)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (`from_dict` reads it back)."""
        f = self.fit
        return {
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "parameters": self.parameters.tolist(),
            "nominal": self.nominal.tolist(),
            "offsets": self.offsets.tolist(),
            "consistent": self.consistent,
            "problems": list(self.problems),
            "shrinkage": self.shrinkage,
            "method": self.method,
            "fit": {
                "samples": f.samples,
                "held_out": f.held_out,
                "rms_nominal": f.rms_nominal.tolist(),
                "rms_identified": f.rms_identified.tolist(),
                "rms_fit": f.rms_fit.tolist(),
                "rank": f.rank,
                "unknowns": f.unknowns,
                "condition": f.condition,
            },
        }

    @classmethod
    def from_dict(cls, data: Any) -> LinkParameters:
        """The parameters of `to_dict`'s output.

        Raises:
            InputError: a missing key or an array of the wrong shape.
        """
        try:
            names = tuple(str(j) for j in data["joint_names"])
            n = len(names)
            arrays = {k: np.array(data[k], dtype=float) for k in ("parameters", "nominal", "offsets")}
            f = data["fit"]
            fit = LinkFit(
                samples=int(f["samples"]),
                held_out=int(f["held_out"]),
                rms_nominal=np.array(f["rms_nominal"], dtype=float),
                rms_identified=np.array(f["rms_identified"], dtype=float),
                rms_fit=np.array(f["rms_fit"], dtype=float),
                rank=int(f["rank"]),
                unknowns=int(f["unknowns"]),
                condition=float(f["condition"]),
            )
            out = cls(
                robot=str(data["robot"]),
                joint_names=names,
                parameters=arrays["parameters"],
                nominal=arrays["nominal"],
                offsets=arrays["offsets"],
                fit=fit,
                consistent=bool(data["consistent"]),
                problems=tuple(str(p) for p in data["problems"]),
                shrinkage=float(data["shrinkage"]),
                method=str(data["method"]),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"not the link parameters of LinkParameters.to_dict: {err!r}") from err
        for key, shape in (("parameters", (n, 10)), ("nominal", (n, 10)), ("offsets", (n,))):
            arr = arrays[key]
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise InputError(
                    f"link parameters `{key}` must be finite with shape {shape}, got {arr.shape}"
                )
        return out


def _raw_inertia(values: np.ndarray) -> pin.Inertia:
    """The inertia of dynamic parameters `values` as given (the folded rotors may make it indefinite)."""
    m = float(values[0])
    c = np.asarray(values[1:4], dtype=float) / m
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = (float(v) for v in values[4:10])
    I_o = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
    out = pin.Inertia(m, c, np.eye(3))
    # Assigning the attribute skips Pinocchio's positivity check (as `model.dynamics` does).
    out.inertia = I_o - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))  # about the centre of mass
    return out


def _parameters(model: pin.Model) -> np.ndarray:
    """(n, 10) dynamic parameters of the model's bodies 1..n."""
    return np.array([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])


def consistency_problems(parameters: np.ndarray, joint_names: Sequence[str]) -> list[str]:
    """Links whose dynamic parameters no rigid body has: one line each, empty if all are physical.

    Checks mass > 0, the rotational inertia about the centre of mass positive definite,
    and its principal moments satisfying the triangle inequality `I_a + I_b >= I_c`.

    Args:
        parameters: (n, 10) dynamic parameters, `PARAMETER_NAMES` order.
        joint_names: (n,) names of the joints moving the links, for the messages.
    """
    out = []
    for i, v in enumerate(np.asarray(parameters, dtype=float)):
        name = joint_names[i]
        m = v[0]
        if not m > 0:
            out.append(f"link of {name}: mass {m:.4g} kg <= 0")
            continue
        c = v[1:4] / m
        I_o = np.array([[v[4], v[5], v[7]], [v[5], v[6], v[8]], [v[7], v[8], v[9]]])
        I_c = I_o - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
        lam = np.linalg.eigvalsh(I_c)
        scale = max(float(np.abs(lam).max()), 1e-12)
        if lam[0] <= 1e-9 * scale:
            out.append(
                f"link of {name}: inertia about the centre of mass not positive definite (eigenvalues {lam})"
            )
        elif lam[0] + lam[1] < lam[2] * (1 - 1e-9):
            out.append(f"link of {name}: principal moments {lam} break the triangle inequality")
    return out


@dataclass
class _Rows:
    """Stacked fit data: per sample, the regressor, the target and the joint values."""

    Y: list[np.ndarray]
    y: list[np.ndarray]
    held: list[np.ndarray]


def _log_rows(
    robot: Robot,
    folded: pin.Model,
    log: Any,
    skip: np.ndarray,
    *,
    window: float,
    stride: int,
    block: float,
    every: int,
) -> tuple[list[np.ndarray], list[np.ndarray], list[bool]]:
    data = folded.createData()
    kin = robot.new_kinematics()
    J = robot.J
    t = np.asarray(log.t, dtype=float)
    Q = np.asarray(log.q, dtype=float)
    TJ = np.asarray(log.tau_J, dtype=float)
    Ys: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    held: list[bool] = []
    for a, b in stretches(log, skip, GAP_PERIODS):
        h = float(np.median(np.diff(t[a:b]))) if b - a > 1 else 0.0
        if h <= 0:
            continue
        w = round(window / h) | 1  # odd
        w = max(w, 5)
        if b - a < 2 * w:
            continue
        seg = Q[a:b]
        V = savgol_filter(seg, w, 3, deriv=1, delta=h, axis=0)
        A = savgol_filter(seg, w, 3, deriv=2, delta=h, axis=0)
        Qs = savgol_filter(seg, w, 3, deriv=0, axis=0)
        half = w // 2
        for k in range(half, b - a - half, stride):
            cfg = kin.configuration(Qs[k])
            Y = pin.computeJointTorqueRegressor(folded, data, cfg, V[k], A[k])
            T, Td = kin.T_and_Tdot(Qs[k], V[k])
            Ys.append(np.array(Y))
            # The rotors' part of the link torque: armature qdd - J d/dt(T qd) (eq. (L)).
            ys.append(TJ[a + k] - folded.armature * A[k] + J * (T @ A[k] + Td @ V[k]))
            held.append(int((t[a + k] - t[0]) // block) % every == every - 1)
    return Ys, ys, held


@dataclass(frozen=True)
class _Normal:
    """Eigen-decomposition of the prior-scaled normal equations: `(A s)^T (A s) = V diag(S^2) V^T`."""

    S: np.ndarray
    V: np.ndarray
    c: np.ndarray  # V^T (A s)^T b
    keep: np.ndarray
    scale: np.ndarray

    def solution(self, ridge: float) -> np.ndarray:
        """`x` of `min ||A x - b||^2 + lambda ||x / s||^2` on the kept directions, `lambda = ridge S_0^2`."""
        lam = ridge * self.S[0] ** 2
        denom = self.S**2 + lam
        gain = np.divide(1.0, denom, out=np.zeros_like(denom), where=self.keep & (denom > 0))
        return np.asarray(self.V @ (gain * self.c)) * self.scale


def _normal(A: np.ndarray, b: np.ndarray, scale: np.ndarray, rcond: float) -> _Normal:
    """The normal equations of `min ||A x - b||` in the unknowns `x / scale`, truncated at `rcond`.

    Normal equations, not an SVD of `A`: the rows are many (samples x joints), the
    unknowns few, and `rcond` >= 1e-6 keeps the squared condition well inside double precision.
    """
    As = A * scale
    G = As.T @ As
    lam, V = np.linalg.eigh(G)
    order = np.argsort(lam)[::-1]
    lam, V = np.maximum(lam[order], 0.0), V[:, order]
    S = np.sqrt(lam)
    keep = rcond * S[0] < S
    return _Normal(S=S, V=V, c=V.T @ (As.T @ b), keep=keep, scale=scale)


def prior_scale(model: pin.Model, n: int, length: float = 0.1) -> np.ndarray:
    """(11 n,) typical sizes of the unknowns: a link's mass, `m L`, `m L^2` (`L` = `length` [m]), 1 N m.

    The regressor's columns are scaled by them, so `rcond` compares the torque a typical
    change of each parameter makes (a column's own norm would make any faint column look
    identifiable, and fit noise into it).
    """
    out = []
    for i in range(1, n + 1):
        m = max(float(model.inertias[i].mass), 0.1)
        out.append([m, *([m * length] * 3), *([m * length**2] * 6)])
    return np.concatenate([np.ravel(out), np.ones(n)])


def _skip_masks(robot: Robot, logs: list[Any], exclude: Sequence[object] | None) -> list[np.ndarray]:
    """Return per log the (T,) bool mask of the samples left out: `exclude` and stale rows."""
    from ...io.log import check_log
    from ..masks import exclusion_mask

    excl = [None] * len(logs) if exclude is None else list(exclude)
    if len(excl) != len(logs):
        raise InputError(f"`exclude` must have one entry per log ({len(logs)}), got {len(excl)}")
    skips = []
    for log, e in zip(logs, excl, strict=True):
        check_log(robot, log, tau_m=False)
        skip = exclusion_mask(log.t, e)
        stale = log.extra.get("stale") if hasattr(log, "extra") else None
        if stale is not None and np.shape(stale) == np.shape(log.t):
            skip = skip | (np.asarray(stale) != 0)
        skips.append(skip)
    return skips


def _samples(
    robot: Robot,
    folded: pin.Model,
    logs: list[Any],
    skips: list[np.ndarray],
    *,
    window: float,
    max_samples: int,
    block: float,
    every: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the regressor (S, n, 10 n), the torques (S, n) and the held-out mask (S,) of all logs."""
    n = robot.n
    total = sum(int((~s).sum()) for s in skips)
    stride = max(1, math.ceil(total / max_samples))
    Ys: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    held: list[bool] = []
    for log, skip in zip(logs, skips, strict=True):
        a, b, c = _log_rows(robot, folded, log, skip, window=window, stride=stride, block=block, every=every)
        Ys += a
        ys += b
        held += c
    mask = np.array(held, dtype=bool)
    unknowns = 10 * n + n
    if (~mask).sum() < 2 * unknowns // n + 1 or (~mask).sum() * n < 2 * unknowns:
        raise LinkIdentificationError(
            f"{int((~mask).sum())} samples to fit {unknowns} unknowns: too little data (each stretch between "
            f"gaps must be at least 2 windows of {window:g} s long)"
        )
    if not mask.any():
        raise LinkIdentificationError(
            f"no held-out sample: the logs are shorter than {every} blocks of {block:g} s; lower `block`"
        )
    return np.stack(Ys), np.stack(ys), mask


def _weighted_normal(
    A: np.ndarray, b: np.ndarray, prior: np.ndarray, rcond: float
) -> tuple[_Normal, int, float]:
    """Return the per-joint weighted least-squares problem, its rank and its condition number."""
    unknowns = A.shape[2]
    # Two-step weights: each joint by the inverse RMS of an unweighted fit's residual.
    x0 = _normal(A.reshape(-1, unknowns), b.ravel(), prior, rcond).solution(0.0)
    sigma = np.sqrt(np.mean((b - A @ x0) ** 2, axis=0))
    sigma = np.maximum(sigma, 1e-6 * max(float(sigma.max()), 1e-12))
    Aw = (A / sigma[None, :, None]).reshape(-1, unknowns)
    bw = (b / sigma[None, :]).ravel()
    normal = _normal(Aw, bw, prior, rcond)
    rank = int(normal.keep.sum())
    cond = float(normal.S[0] / normal.S[normal.keep][-1])
    return normal, rank, cond


def _physical_fit(
    normal: _Normal,
    links_of: Callable[[np.ndarray], np.ndarray],
    joint_names: Sequence[str],
    physical: Physical,
) -> tuple[np.ndarray, float, list[str]]:
    """Return `(dx, shrinkage, problems)`: the fit, refused or shrunk toward the URDF as `physical` asks."""
    dx = normal.solution(0.0)
    problems = consistency_problems(links_of(dx), joint_names)
    shrinkage = 0.0
    if problems and physical == "refuse":
        raise LinkIdentificationError(
            "the identified link parameters are not physical: "
            + "; ".join(problems)
            + " (identify with physical='shrink' or 'report', or give richer motion)"
        )
    if problems and physical == "shrink":
        lo, hi = -12.0, 2.0
        if consistency_problems(links_of(normal.solution(10.0**hi)), joint_names):
            raise LinkIdentificationError(
                "the URDF's own link parameters are not physical: " + "; ".join(problems)
            )
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            trial = normal.solution(10.0**mid)
            if consistency_problems(links_of(trial), joint_names):
                lo = mid
            else:
                hi = mid
        shrinkage = 10.0**hi
        dx = normal.solution(shrinkage)
        problems = consistency_problems(links_of(dx), joint_names)
    return dx, shrinkage, problems


def _link_fit(
    A_all: np.ndarray, b_all: np.ndarray, mask: np.ndarray, dx: np.ndarray, rank: int, cond: float
) -> LinkFit:
    """Return the fit statistics of `dx` on the fitted and the held-out (`mask`) samples."""
    A = A_all[~mask]
    b = b_all[~mask]
    held_A = A_all[mask]
    held_b = b_all[mask]
    rms_nominal = np.sqrt(np.mean(held_b**2, axis=0))
    rms_identified = np.sqrt(np.mean((held_b - held_A @ dx) ** 2, axis=0))
    rms_fit = np.sqrt(np.mean((b - A @ dx) ** 2, axis=0))
    return LinkFit(
        samples=int((~mask).sum()),
        held_out=int(mask.sum()),
        rms_nominal=rms_nominal,
        rms_identified=rms_identified,
        rms_fit=rms_fit,
        rank=rank,
        unknowns=A_all.shape[2],
        condition=cond,
    )


def identify_link(
    robot: Robot,
    logs: Sequence[Any],
    *,
    exclude: Sequence[object] | None = None,
    window: float = 0.051,
    max_samples: int = 20000,
    holdout: float = 0.2,
    block: float = 1.0,
    rcond: float = 1e-4,
    physical: Physical = "report",
) -> LinkParameters:
    """Identify the links' inertial parameters and the torque sensors' offsets from fault-free logs.

    The method is the module docstring's: Pinocchio's joint torque regressor on the
    rotor-folded model, `q` differentiated by a Savitzky-Golay filter, base parameters by
    a truncated pseudo-inverse from the URDF's values, two-step weights per joint, a
    physical-consistency check, statistics on held-out blocks.

    Args:
        robot: the robot (its URDF gives the nominal parameters; its rotor data the known
            rotor terms).
        logs: fault-free logs of this robot (`q`, `tau_J`; no `tau_m` needed), e.g.
            `jtfdi.load_log(path, format="iiwa")`.
        exclude: per log, samples to leave out: None, a (T,) bool mask or `(start, end)`
            intervals [s] (e.g. contacts).
        window: length of the Savitzky-Golay window [s] (cubic; rounded to an odd number of
            samples, at least 5).
        max_samples: at most about this many samples enter the fit and the held-out set
            together (evenly strided; the regressor costs 7 x 70 numbers a sample on a 7-joint arm).
        holdout: fraction of the blocks kept out of the fit for the statistics (0 < holdout < 1).
        block: length of those blocks [s].
        rcond: singular values of the column-scaled regressor below `rcond` times the
            largest are directions not identified (held at the URDF's values).
        physical: what to do with a fit no rigid body has: `"shrink"`, `"report"` or
            `"refuse"` (module docstring).

    Returns:
        The parameters, offsets and fit statistics.

    Raises:
        InputError: bad options, or `exclude` not one entry per log.
        LogError: a log of another robot, or non-finite `q`/`tau_J`.
        LinkIdentificationError: too few samples to fit or to hold out, or (with
            `physical="refuse"`) a fit that is not physical.
    """
    if not isinstance(robot, Robot):
        raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
    logs = list(logs)
    if not logs:
        raise InputError("`logs` is empty: identify on at least one fault-free log")
    window = positive(window, "window")
    max_samples = integer(max_samples, "max_samples", 100)
    holdout = positive(holdout, "holdout")
    if not holdout < 1:
        raise InputError(f"`holdout` must be in (0, 1), got {holdout!r}")
    block = positive(block, "block")
    rcond = positive(rcond, "rcond")
    if physical not in PHYSICAL:
        raise InputError(f"`physical` must be one of {', '.join(PHYSICAL)}, got {physical!r}")
    n = robot.n
    skips = _skip_masks(robot, logs, exclude)
    every = max(2, round(1.0 / holdout))
    folded = rotor_model(robot, "exact")
    unknowns = 10 * n + n
    Y, y, mask = _samples(
        robot, folded, logs, skips, window=window, max_samples=max_samples, block=block, every=every
    )
    theta_links = _parameters(robot.model)
    theta_fold = _parameters(folded)
    x_nom = np.concatenate([theta_fold.ravel(), np.zeros(n)])
    eye = np.broadcast_to(np.eye(n), (Y.shape[0], n, n))
    A_all = np.concatenate([Y, eye], axis=2)  # (S, n, unknowns)
    b_all = y - np.einsum("sij,j->si", A_all, x_nom)
    fit_rows = ~mask
    A = A_all[fit_rows]
    b = b_all[fit_rows]
    prior = prior_scale(robot.model, n)
    normal, rank, cond = _weighted_normal(A, b, prior, rcond)

    def links_of(d: np.ndarray) -> np.ndarray:
        return np.asarray(theta_links + d[: 10 * n].reshape(n, 10))

    dx, shrinkage, problems = _physical_fit(normal, links_of, robot.joint_names, physical)
    if problems and physical == "report":
        warnings.warn(
            "the identified link parameters are not physical (the torques they predict are; only the base "
            "parameters are identified): " + "; ".join(problems),
            ModelWarning,
            stacklevel=2,
        )
    params = links_of(dx)
    offsets = dx[10 * n :].copy()
    fit = _link_fit(A_all, b_all, mask, dx, rank, cond)
    method = (
        f"joint torque regressor, Savitzky-Golay {window:g} s (cubic), rank {rank} of {unknowns} "
        f"(rcond {rcond:g}), weighted per joint, {int(fit_rows.sum())} samples fitted, "
        f"{int(mask.sum())} held out (every {every}th block of {block:g} s)"
        + (f", shrunk toward the URDF (lambda {shrinkage:.3g})" if shrinkage else "")
    )
    return LinkParameters(
        robot=robot.name,
        joint_names=robot.joint_names,
        parameters=params,
        nominal=theta_links,
        offsets=offsets,
        fit=fit,
        consistent=not problems,
        problems=tuple(problems),
        shrinkage=shrinkage,
        method=method,
    )


# --------------------------------------------------------------------------- motion scale
#: Reference period of the quantisation feature of `motion_features` [s].
DT_REF = 1e-3
#: Time constant of the slow features of `motion_features` [s]: longer than the torque's lag
#: behind `q` (on the iiwa, `tau_J` settles for 0.1-0.2 s after a joint stops; 40 ms at 1 kHz).
SLOW_MEMORY = 0.25


def _low_pass(t: np.ndarray, x: np.ndarray, K: float) -> np.ndarray:
    """`f_k = a_k f_{k-1} + (1 - a_k) x_k`, `a_k = exp(-K h_k)`, `f_0 = 0`: the residual's own filter."""
    h = np.diff(t)
    a = np.exp(-K * h)
    f = np.zeros_like(x)
    # lfilter over each run of equal steps (one run on a regular log, a few more at gaps).
    change = np.flatnonzero(np.abs(np.diff(h)) > 1e-9 * np.maximum(h[1:], 1e-300)) + 1
    state = np.zeros(x.shape[1])
    for lo, hi in zip(np.r_[0, change], np.r_[change, h.size], strict=True):
        if hi <= lo:
            continue
        ak = float(a[lo])
        out, _ = lfilter([1.0 - ak], [1.0, -ak], x[lo + 1 : hi + 1], axis=0, zi=(ak * state)[None, :])
        f[lo + 1 : hi + 1] = out
        state = out[-1]
    return f


def motion_features(t: np.ndarray, velocity: np.ndarray, K: float) -> np.ndarray:
    """(T, 2 + 4n) features the link-side model error's variance grows with (`LinkCalibration.scale`).

    Why these: what the identified model misses is a torque that grows with the
    motion (on the iiwa the measured torque lags `q` by 40-150 ms, an error of about
    the lag times `dtau/dt`, and unmodelled inertia times `qdd`), joint by joint, and the
    differenced velocity's quantisation noise grows as `1/h`. So the variance of joint
    i's residual is modelled as

        sigma_i^2 = s_i0 + s_i1 (DT_REF / h)^2 + sum_j sum_F (b_ijF F[v_j^2] + c_ijF F[a_j^2])

    with `h` the sample's step, `a_j` the difference of `v_j` between samples and `F` two
    causal first-order low-passes: the residual's own (`K / (s + K)`) and a slower one
    (`SLOW_MEMORY`), which holds the motion's memory while the lagging torque settles after
    a stop. `MotionScale` computes the same sample by sample.

    Args:
        t: (T,) sample times [s].
        velocity: (T, n) the velocity the observer used [rad/s].
        K: the observer's gain (the smallest, if per joint) [1/s].

    Returns:
        (T, 2 + 4n) columns `1, (DT_REF/h)^2`, then `F[v_j^2]`, `F[a_j^2]` (j = 1..n) through
        the fast filter, then the same through the slow one [-, -, rad^2/s^2, rad^2/s^4, ...].
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(velocity, dtype=float)
    T = v.shape[0]
    h = np.diff(t)
    acc = np.zeros_like(v)
    acc[1:] = np.diff(v, axis=0) / h[:, None]
    x = np.concatenate([v**2, acc**2], axis=1)
    quant = np.empty(T)
    quant[1:] = (DT_REF / h) ** 2
    quant[0] = 1.0  # the first sample has no step (never tested); as `MotionScale`
    head = np.column_stack([np.ones(T), quant])
    fast = _low_pass(t, x, K)
    slow = _low_pass(t, x, 1.0 / SLOW_MEMORY)
    return np.concatenate([head, fast, slow], axis=1)


class MotionScale:
    """`motion_sigma` of `motion_features`, sample by sample (the streaming observer's).

    Args:
        scale: (n, 2 + 4n) coefficients (`LinkCalibration.scale`).
        K: the observer's gain (the smallest) [1/s].
    """

    def __init__(self, scale: np.ndarray, K: float) -> None:
        self.scale = np.asarray(scale, dtype=float)
        self.K = float(K)
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self._prev: tuple[float, np.ndarray] | None = None
        self._fast = np.zeros((self.scale.shape[1] - 2) // 2)
        self._slow = np.zeros_like(self._fast)

    def step(self, t: float, v: np.ndarray) -> np.ndarray:
        """(n,) sigma at this sample [N m] (the first sample: at rest, with a 1 ms step)."""
        v = np.asarray(v, dtype=float)
        if self._prev is None:
            quant = 1.0
        else:
            t0, v0 = self._prev
            h = t - t0
            x = np.concatenate([v**2, ((v - v0) / h) ** 2])
            a, b = math.exp(-self.K * h), math.exp(-h / SLOW_MEMORY)
            self._fast = a * self._fast + (1.0 - a) * x
            self._slow = b * self._slow + (1.0 - b) * x
            quant = (DT_REF / h) ** 2
        self._prev = (t, v.copy())
        feats = np.concatenate([[1.0, quant], self._fast, self._slow])
        return np.sqrt(np.maximum(self.scale @ feats, 0.0))


def motion_sigma(scale: np.ndarray, features: np.ndarray) -> np.ndarray:
    """(T, n) `sigma_i = sqrt(scale_i . features)` of `motion_features` [N m]."""
    return np.sqrt(np.maximum(features @ np.asarray(scale, dtype=float).T, 0.0))
