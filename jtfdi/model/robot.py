"""The rotor model of a serial arm, built from a URDF: joint axes, T(q), its derivative, rotor data."""

from __future__ import annotations

import math
import threading
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from .._checks import check_vector
from ..exceptions import InputError, ModelWarning, RobotFileError, RobotModelError
from . import rotors as _rotors
from .bounds import Bounds, workspace_bounds
from .coupling import CouplingBounds, coupling_bounds
from .kinematics import AxisChain, Kinematics
from .plausibility import check_chain_axes, check_inertials
from .urdf import UrdfJoint, UrdfTree, read_urdf

SUPPORTED = ("revolute", "continuous")


@dataclass(frozen=True)
class JointLimits:
    """Joint limits of the chain; continuous joints have infinite position limits.

    Attributes:
        lower: (n,) lower position limits [rad].
        upper: (n,) upper position limits [rad].
        velocity: (n,) velocity limits [rad/s] (inf where the URDF gives none).
        effort: (n,) effort limits [N m] (inf where the URDF gives none).
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class Robot:
    """Rotor model of a serial chain: `J d/dt(T(q) qd) = tau_m - tau_J + f`, eq. (5).

    Build one with `jtfdi.from_urdf` or `jtfdi.load`. The joint angles `q`
    are always (n,) angles [rad], also for continuous joints, which Pinocchio
    stores as (cos, sin).

    Threads: a `Robot` may be shared by threads (a `ThreadPoolExecutor`, Dask's
    threaded workers). `T`, `Tdot`, `T_and_Tdot`, `axes` and `configuration` run
    in `kinematics`, which is per thread (each thread gets its own Pinocchio
    Data on first use); `axes_batch` and `bounds` share only read-only data, and
    `bounds()` computes a cached value once, whichever thread asks first. What
    may not be shared: `data` (one Pinocchio Data for the caller's own Pinocchio
    calls), a `Kinematics` from `new_kinematics()`, and the objects built on a
    robot that keep state (a `Detector`, a `Plant`'s Data, a `Viewer`): give
    each thread its own. A Robot pickles (for process pools) without its Data.

    Memory: a Pinocchio Data holds four (n, n, n) tensors (second-order
    derivatives), about 270 MB at n = 200, so the Data are made on first use
    only: a Robot that is not asked for kinematics holds none.

    Attributes:
        name: robot name.
        n: number of joints of the chain.
        joint_names: (n,) chain joint names, base first.
        model: the Pinocchio model of the chain (off-chain joints locked, fixed joints merged).
        data: a Pinocchio Data of `model` for the caller's own calls, made on first use
            (one for every thread: not safe to share).
        kinematics: this thread's `Kinematics` of the chain (made on first use in each thread).
        rotor: the rotor data and their sources.
        limits: joint limits.
        urdf_path: the URDF file the model came from.
        package_dirs: folders that resolve `package://` mesh paths.
        locked: `{joint: value}` of the joints locked off the chain [rad or m].
        tip: the tip link of the chain.
        base: the base link of the chain.
    """

    def __init__(
        self,
        *,
        name: str,
        model: pin.Model,
        joint_names: Sequence[str],
        continuous: Sequence[bool],
        rotor: _rotors.RotorData,
        urdf_path: Path,
        package_dirs: tuple[str, ...],
        locked: Mapping[str, float],
        base: str,
        tip: str,
        full_model: pin.Model,
        urdf_xml: str,
        locked_ids: Sequence[int],
        q_reference: np.ndarray,
    ) -> None:
        self.name = name
        self.model = model
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self.rotor = rotor
        self.urdf_path = urdf_path
        self.package_dirs = package_dirs
        self.locked = dict(locked)
        self.base = base
        self.tip = tip
        self._full_model = full_model
        self._urdf_xml = urdf_xml
        self._locked_ids = list(locked_ids)
        self._q_reference = q_reference
        self.continuous = np.asarray(continuous, dtype=bool)
        self._idx_q = np.array([model.joints[i].idx_q for i in range(1, model.njoints)])
        self._threads_init()
        lower = np.where(self.continuous, -np.inf, model.lowerPositionLimit[self._idx_q])
        upper = np.where(self.continuous, np.inf, model.upperPositionLimit[self._idx_q])
        empty = ~self.continuous & ~(upper > lower)
        if empty.any():
            # A revolute joint whose URDF gives no range (lower = upper, often 0 = 0) would make
            # every sampled bound a single point and every default motion stand still.
            names = ", ".join(self.joint_names[i] for i in np.flatnonzero(empty))
            warnings.warn(
                f"revolute joint(s) {names} have an empty range in the URDF (lower >= upper); "
                f"treated as unlimited, sampled over [-pi, pi]",
                ModelWarning,
                stacklevel=3,
            )
            lower = np.where(empty, -np.inf, lower)
            upper = np.where(empty, np.inf, upper)
        vel = np.asarray(model.velocityLimit, dtype=float).copy()
        eff = np.asarray(model.effortLimit, dtype=float).copy()
        vel[vel <= 0] = np.inf
        eff[eff <= 0] = np.inf
        self.limits = JointLimits(lower=lower, upper=upper, velocity=vel, effort=eff)
        self._bounds_cache: dict[tuple, Bounds] = {}

    def _threads_init(self) -> None:
        # T and Tdot run their kinematics in a Data of each thread's own, read through cached views.
        self._local = threading.local()
        self._bounds_lock = threading.Lock()

    def __getstate__(self) -> dict:
        # Pickled without the per-thread state and the lazily made Data (rebuilt on first use).
        state = self.__dict__.copy()
        for key in ("_local", "_bounds_lock", "data"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._threads_init()

    @property
    def kinematics(self) -> Kinematics:
        """This thread's `Kinematics` (its own Pinocchio Data), made on its first use in the thread."""
        try:
            return self._local.kinematics
        except AttributeError:
            kin = self._local.kinematics = self.new_kinematics()
            return kin

    @cached_property
    def data(self) -> pin.Data:
        """A Pinocchio Data of `model` for the caller's own Pinocchio calls (one, shared by threads)."""
        return self.model.createData()

    # ------------------------------------------------------------------ data
    @property
    def rotor_inertia(self) -> np.ndarray:
        """(n,) rotor polar inertias `Jr` [kg m^2]."""
        return self.rotor.rotor_inertia

    @property
    def gear_ratio(self) -> np.ndarray:
        """(n,) signed gear ratios `N` [-]."""
        return self.rotor.gear_ratio

    @property
    def J(self) -> np.ndarray:
        """(n,) joint-side rotor inertias `N^2 Jr` [kg m^2]: the diagonal of the paper's `J`."""
        return self.rotor.J

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n}, joints={list(self.joint_names)})"

    # ------------------------------------------------------------ configuration
    def new_kinematics(self) -> Kinematics:
        """A `Kinematics` of this chain with a Pinocchio Data of its own (for one thread)."""
        return Kinematics(self.model, self.rotor.gear_ratio, self.continuous)

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration of joint angles `q` (continuous joints as cos, sin).

        Args:
            q: (n,) joint angles [rad].

        Returns:
            (model.nq,) configuration vector.
        """
        q = check_vector(q, self.n, "q")
        try:  # the hot path: this thread's Kinematics without the property's call
            kin = self._local.kinematics
        except AttributeError:
            kin = self.kinematics
        return kin.configuration(q)

    def angles(self, configuration: np.ndarray) -> np.ndarray:
        """Joint angles `q` (n,) [rad] of a Pinocchio configuration (inverse of `configuration`)."""
        cfg = check_vector(configuration, self.model.nq, "configuration")
        q = cfg[self._idx_q].copy()
        for k in np.flatnonzero(self.continuous):
            i = self._idx_q[k]
            q[k] = math.atan2(cfg[i + 1], cfg[i])
        return q

    def neutral(self) -> np.ndarray:
        """(n,) joint angles at the middle of the joint range (0 for continuous joints) [rad]."""
        lo = np.where(np.isfinite(self.limits.lower), self.limits.lower, -math.pi)
        hi = np.where(np.isfinite(self.limits.upper), self.limits.upper, math.pi)
        mid = 0.5 * (lo + hi)
        inside = (lo <= 0.0) & (hi >= 0.0)
        return np.where(inside & ~np.isfinite(self.limits.lower), 0.0, mid)

    def sample_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper), each (n,) [rad]: joint limits with [-pi, pi] for continuous joints."""
        lo = np.where(np.isfinite(self.limits.lower), self.limits.lower, -math.pi)
        hi = np.where(np.isfinite(self.limits.upper), self.limits.upper, math.pi)
        return lo, hi

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        """(n,) joint angles drawn uniformly inside `sample_range()` [rad]."""
        lo, hi = self.sample_range()
        return rng.uniform(lo, hi)

    # --------------------------------------------------------------- kinematics
    # The checked entry points of `Robot.kinematics` (model/kinematics.py holds the arithmetic).
    # Each call returns fresh arrays.
    def axes(self, q: np.ndarray) -> np.ndarray:
        """Joint axes `z_k` in the world frame, eq. (3).

        Args:
            q: (n,) joint angles [rad].

        Returns:
            (3, n) unit axes, column k is `z_k`.
        """
        try:  # the hot path: this thread's Kinematics without the property's call
            kin = self._local.kinematics
        except AttributeError:
            kin = self.kinematics
        return kin.axes(check_vector(q, self.n, "q")).copy()

    def axes_batch(self, Q: np.ndarray) -> np.ndarray:
        """Joint axes `z_k` for many configurations, by vectorised forward kinematics.

        Args:
            Q: (K, n) joint angles [rad].

        Returns:
            (K, 3, n) axes; `[k, :, i]` equals `axes(Q[k])[:, i]`.
        """
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.n:
            raise InputError(f"`Q` must have shape (K, {self.n}), got {Q.shape}")
        if not np.all(np.isfinite(Q)):
            raise InputError("`Q` must be finite")
        return self.axis_chain.axes(np.ascontiguousarray(Q.T)).transpose(2, 0, 1).copy()

    @cached_property
    def axis_chain(self) -> AxisChain:
        """Vectorised forward kinematics of the axes (`model/kinematics.py`), built once."""
        return AxisChain(self.model)

    def T(self, q: np.ndarray) -> np.ndarray:
        """Rotor coupling matrix `T(q)`, eq. (3) generalised to geared joints (ERRATA 1).

        `T = I + tril(Z^T Z, -1)` with row i scaled by `1/N_i`.

        Args:
            q: (n,) joint angles [rad].

        Returns:
            (n, n) unit lower-triangular matrix.
        """
        try:  # the hot path: this thread's Kinematics without the property's call
            kin = self._local.kinematics
        except AttributeError:
            kin = self.kinematics
        return kin.T(check_vector(q, self.n, "q"))

    def Tdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Time derivative `Td(q, v)` of `T` along joint velocity `v`, closed form (ERRATA 1).

        `Td_ij = (1/N_i) sum_{m=j+1}^{i-1} v_m z_m . (z_i x z_j)` for i > j,
        computed as `tril(Zd^T Z + Z^T Zd, -1) / N_i` with `Zd` the angular
        part of Pinocchio's Jacobian time variation.

        Args:
            q: (n,) joint angles [rad].
            v: (n,) joint velocities [rad/s].

        Returns:
            (n, n) strictly lower-triangular matrix [1/s].
        """
        try:  # the hot path: this thread's Kinematics without the property's call
            kin = self._local.kinematics
        except AttributeError:
            kin = self.kinematics
        return kin.Tdot(check_vector(q, self.n, "q"), check_vector(v, self.n, "v"))

    def T_and_Tdot(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`T(q)` and `Td(q, v)` from one kinematics pass (see `T`, `Tdot`)."""
        try:  # the hot path: this thread's Kinematics without the property's call
            kin = self._local.kinematics
        except AttributeError:
            kin = self.kinematics
        return kin.T_and_Tdot(check_vector(q, self.n, "q"), check_vector(v, self.n, "v"))

    # ------------------------------------------------------------------- bounds
    def bounds(
        self,
        *,
        samples: int = 2048,
        seed: int = 0,
        refine: int = 4,
        progress: Callable[[float], None] | None = None,
    ) -> Bounds:
        """Workspace constants of ERRATA section 4 over the joint limits (cached).

        Safe to call from several threads: the first computes, the others wait for its value.

        Args:
            samples: number of Sobol samples of the joints that matter (q_2..q_{n-1}).
            seed: seed of the scrambled Sobol sequence.
            refine: number of best samples refined locally, per quantity.
            progress: called with the fraction done (0 to 1) while the bounds are computed
                (not when they come from the cache), e.g. a `jtfdi.cli.Progress` bar.

        Returns:
            `lam_lo`, `lam_hi` (eigenvalue bounds of `T^T J T` [kg m^2]), `T_max`,
            `c_prime` [kg m^2] and how they were found.
        """
        key = (samples, seed, refine)
        cached = self._bounds_cache.get(key)
        if cached is not None:
            return cached
        with self._bounds_lock:
            if key not in self._bounds_cache:
                lo, hi = self.sample_range()
                self._bounds_cache[key] = workspace_bounds(
                    axes=self.axes_batch,
                    J=self.J,
                    N=self.gear_ratio,
                    lower=lo,
                    upper=hi,
                    samples=samples,
                    seed=seed,
                    refine=refine,
                    progress=progress,
                    axes_one=self.kinematics.axes,
                )
            return self._bounds_cache[key]

    def computed_bounds(self) -> dict[tuple, Bounds | CouplingBounds]:
        """A copy of the bounds and couplings computed so far, by their settings (for a disk cache)."""
        return dict(self._bounds_cache)

    def prime_bounds(self, entries: Mapping[tuple, Bounds | CouplingBounds]) -> None:
        """Take bounds computed before for this very robot (`computed_bounds` of an equal robot).

        `jtfdi.io.user_config` keys them by a hash of what they depend on; a wrong entry
        here would give wrong thresholds, so only that cache should call this.
        """
        with self._bounds_lock:
            for key, value in entries.items():
                self._bounds_cache.setdefault(key, value)  # type: ignore[arg-type]

    def coupling(self, *, samples: int = 2048, seed: int = 0) -> CouplingBounds:
        """Joint-by-joint bounds of the entries of T and Td over the joint limits (cached).

        The per-joint (cascade) thresholds use them; see `jtfdi.model.coupling`.

        Args:
            samples: number of Sobol samples of q_2..q_{n-1}.
            seed: seed of the scrambled Sobol sequence.
        """
        key = ("coupling", samples, seed)
        if key not in self._bounds_cache:
            lo, hi = self.sample_range()
            self._bounds_cache[key] = coupling_bounds(  # type: ignore[assignment]
                axes=self.axes_batch, n=self.n, lower=lo, upper=hi, samples=samples, seed=seed
            )
        return self._bounds_cache[key]  # type: ignore[return-value]

    # ------------------------------------------------------------ visualisation
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry of the chain, reduced like `model` (meshes resolved by `package_dirs`).

        Raises:
            RobotFileError: a visual mesh file of the URDF is missing; the message names it.
        """
        try:
            geom = pin.buildGeomFromUrdfString(
                self._full_model,
                self._urdf_xml,
                pin.GeometryType.VISUAL,
                None,
                list(self.package_dirs),
            )
        except (ValueError, RuntimeError) as err:  # Pinocchio: "Mesh <file> could not be found."
            raise RobotFileError(
                f"visual mesh of {self.urdf_path.name}: {err} (package_dirs: {', '.join(self.package_dirs)})"
            ) from err
        for obj in geom.geometryObjects:
            # Primitives have a type name here (BOX, CYLINDER); a mesh, its resolved file.
            mesh = Path(obj.meshPath)
            if mesh.suffix and not mesh.is_file():
                raise RobotFileError(
                    f"visual mesh of {self.urdf_path.name}, link geometry '{obj.name}': file {mesh} not found"
                )
        if not self._locked_ids:
            return geom
        _, reduced = pin.buildReducedModel(self._full_model, geom, self._locked_ids, self._q_reference)
        return reduced


def _pinocchio_xml(path: Path, tree: UrdfTree) -> str:
    """The URDF text for Pinocchio, with links renamed where a joint has the same name.

    Pinocchio's `buildReducedModel` fails on a link and a joint of the same
    name ("Several frames match the filter", seen on so100's `gripper`); such
    links get the suffix `__link` in the model's frames only.
    """
    text = path.read_text()
    clash = set(tree.links) & set(tree.joints)
    if not clash:
        return text
    root = ET.fromstring(text)
    for el in root.iter():
        if el.tag == "link" and el.attrib.get("name") in clash:
            el.attrib["name"] += "__link"
        elif el.tag in ("parent", "child") and el.attrib.get("link") in clash:
            el.attrib["link"] += "__link"
    return ET.tostring(root, encoding="unicode")


#: Joint types with more than one coordinate: neither on the chain nor lockable at a scalar.
MULTI = ("floating", "planar")


def _way_out(chain: Sequence[UrdfJoint], k: int) -> str:
    """How to leave joint `chain[k]` out of the chain: start after it, or end before it."""
    j = chain[k]
    ways = []
    if any(c.type not in MULTI for c in chain[k + 1 :]):
        ways.append(f"start the chain after it (`base='{j.child}'`)")
    if k > 0:
        ways.append(f"end it before it (`tip='{j.parent}'`)")
    return " or ".join(ways) or "jtfdi models chains of revolute and continuous joints only"


def _check_chain_types(chain: Sequence[UrdfJoint], file: str) -> None:
    """Refuse a chain joint jtfdi cannot model (not revolute or continuous, or a `<mimic>` one).

    Raises:
        RobotModelError: naming the joint and the way out that works for it.
    """
    for k, j in enumerate(chain):
        if j.type in MULTI:
            raise RobotModelError(
                f"joint '{j.name}' on the chain is {j.type}, which jtfdi can neither model nor lock "
                f"at a scalar: {_way_out(chain, k)}"
            )
        if j.type not in SUPPORTED:
            raise RobotModelError(
                f"joint '{j.name}' on the chain is {j.type}; jtfdi supports revolute and "
                f"continuous joints: lock it (`lock={{'{j.name}': value}}`) or choose another `tip`"
            )
        if j.mimic is not None:
            before = f" or end the chain before it (`tip='{j.parent}'`)" if k > 0 else ""
            raise RobotModelError(
                f"joint '{j.name}' on the chain mimics joint '{j.mimic}' (<mimic> in {file}), so it has "
                f"no rotor of its own: lock it (`lock={{'{j.name}': value}}`){before}"
            )


def _check_lock(tree: UrdfTree, lock: Mapping[str, object], path_joints: Sequence[UrdfJoint]) -> None:
    """Refuse `lock` values that are not finite numbers, and joints that cannot be locked at one.

    Raises:
        RobotModelError: `lock` names a floating or planar joint (the message says how to
            leave it off the chain instead).
        InputError: a value that is not a real number, or not finite.
    """
    on_path = {j.name for j in path_joints}
    for name, value in lock.items():
        joint = tree.joints[name]
        if joint.type in MULTI:
            if name in on_path:
                chain = [j for j in path_joints if j.name == name or j.name not in lock]
                hint = _way_out(chain, [j.name for j in chain].index(name))
            else:
                hint = "off the chain it stays at its neutral pose: drop it from `lock`"
            raise RobotModelError(
                f"`lock` names joint '{name}', which is {joint.type}: it cannot be locked at a scalar; {hint}"
            )
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise InputError(
                f"`lock['{name}']` must be a number [rad or m], got {type(value).__name__} {value!r}"
            )
        if not math.isfinite(float(value)):
            raise InputError(f"`lock['{name}']` must be finite [rad or m], got {value!r}")


def _check_lock_limits(full: pin.Model, jid: int, value: float) -> None:
    """Warn when a joint is locked outside its URDF position limits (a revolute or prismatic one).

    Warns:
        ModelWarning: naming the joint, the value and the limits.
    """
    jm = full.joints[jid]
    lo, hi = float(full.lowerPositionLimit[jm.idx_q]), float(full.upperPositionLimit[jm.idx_q])
    if lo < hi and not lo <= value <= hi:
        unit = "m" if jm.shortname().startswith("JointModelP") else "rad"  # PX, PY, PZ, PrismaticUnaligned
        warnings.warn(
            f"`lock` puts joint '{full.names[jid]}' at {value:g} {unit}, outside its limits "
            f"[{lo:g}, {hi:g}] {unit}",
            ModelWarning,
            stacklevel=4,
        )


def _reduced_model(
    path: Path, xml: str, names: Sequence[str], lock: Mapping[str, float]
) -> tuple[pin.Model, pin.Model, list[int], np.ndarray]:
    """Pinocchio's model of the URDF, and the serial chain `names` with the other joints locked.

    Returns:
        `(full, model, locked_ids, q_ref)`: the full model, the reduced one, the ids (in the
        full model) of the locked joints, and the full configuration they are locked at.

    Raises:
        RobotModelError: Pinocchio cannot read the URDF, a joint cannot be locked at a
            scalar, or the reduced model is not the serial chain.
    """
    try:
        full = pin.buildModelFromXML(xml)
    except (RuntimeError, ValueError) as err:
        raise RobotModelError(f"Pinocchio cannot read {path}: {err}") from err
    q_ref = pin.neutral(full)
    locked_ids = []
    for jid in range(1, full.njoints):
        jname = full.names[jid]
        if jname in names:
            continue
        locked_ids.append(jid)
        jm = full.joints[jid]
        value = float(lock.get(jname, 0.0))
        if jm.nq == 1:
            if jname in lock:
                _check_lock_limits(full, jid, value)
            q_ref[jm.idx_q] = value
        elif jm.nq == 2 and jm.nv == 1:
            q_ref[jm.idx_q : jm.idx_q + 2] = (math.cos(value), math.sin(value))
        elif jname in lock:
            raise RobotModelError(f"joint '{jname}' has {jm.nq} coordinates; it cannot be locked at a scalar")
    model = pin.buildReducedModel(full, locked_ids, q_ref) if locked_ids else full
    if [model.names[i] for i in range(1, model.njoints)] != names:
        raise RobotModelError(f"reduced model joints {list(model.names)[1:]} do not match the chain {names}")
    for i in range(1, model.njoints):
        if model.parents[i] != i - 1:
            raise RobotModelError(f"joint '{model.names[i]}' is not serial in the reduced model")
    return full, model, locked_ids, q_ref


def from_urdf(
    path: str | Path,
    *,
    tip: str | None = None,
    base: str | None = None,
    rotor_inertia: _rotors.RotorSpec = None,
    gear_ratio: _rotors.RotorSpec = None,
    srdf: str | Path | None = None,
    package_dirs: Sequence[str | Path] | str | Path | None = None,
    lock: Mapping[str, float] | None = None,
    name: str | None = None,
    _argument_label: str = _rotors.ARGUMENT,
) -> Robot:
    """Build the rotor model of the serial chain of a URDF from `base` to `tip`.

    Args:
        path: URDF file.
        tip: last link of the chain; needed when the movable joints branch.
        base: first link of the chain (default: the URDF's root).
        rotor_inertia: rotor polar inertia `Jr` [kg m^2]: scalar, length-n sequence
            or `{joint: value}`.
        gear_ratio: signed gear ratio `N` [-], same forms.
        srdf: SRDF file whose `<rotor_params>` give `Jr` (`mass`) and `N`.
        package_dirs: folders that resolve `package://` mesh paths (default: the
            URDF's folder and its parents).
        lock: `{joint: value}` for joints off the chain [rad or m]; the others lock at 0.
            Naming a chain joint here removes it from the chain. Only joints of one
            coordinate (revolute, continuous, prismatic) lock at a value; a floating or
            planar base is left off the chain with `base` instead.
        name: robot name (default: the URDF's `<robot name>`).

    Returns:
        The robot.

    Raises:
        RobotFileError: the URDF or SRDF does not exist.
        RobotModelError: malformed XML, not one tree (loops, two parents, duplicated
            names), tree without `tip`, unknown link or joint, a prismatic, floating,
            planar or `<mimic>` joint on the chain (the message names the way out:
            `lock`, `base` or `tip`), a floating or planar joint in `lock`, a zero axis
            on the chain, a moving link's mass or inertia no body has (negative, above
            `plausibility.MAX_LINK_MASS`, not positive semi-definite; see
            `jtfdi.model.plausibility`).
        RotorDataError: rotor data missing, of wrong length, or not physical.
        InputError: a `lock` value that is not a finite number.

    Warns:
        ModelWarning: a joint locked outside its URDF position limits.
    """
    path = Path(path)
    tree = read_urdf(path)
    lock = dict(lock or {})
    unknown = [j for j in lock if j not in tree.joints]
    if unknown:
        raise RobotModelError(
            f"`lock` names joint(s) {', '.join(map(repr, unknown))} not in {path.name}; "
            f"joints are {', '.join(tree.joints)}"
        )
    for label, link in (("base", base), ("tip", tip)):
        if link is not None and link not in tree.links:
            raise RobotModelError(
                f"{label} link '{link}' not in {path.name}; links are {', '.join(tree.links)}"
            )
    base = base or tree.root
    tip = tip or tree.default_tip(base)
    path_joints = tree.movable_path(base, tip)
    _check_lock(tree, lock, path_joints)
    chain = [j for j in path_joints if j.name not in lock]
    _check_chain_types(chain, path.name)
    if not chain:
        raise RobotModelError(f"no revolute joint between '{base}' and '{tip}' in {path.name}")
    names = [j.name for j in chain]
    check_chain_axes(tree, names)
    check_inertials(tree, tree.subtree(chain[0].child))

    xml = _pinocchio_xml(path, tree)
    full, model, locked_ids, q_ref = _reduced_model(path, xml, names, lock)

    rotor = _rotors.resolve(
        tree,
        names,
        rotor_inertia=rotor_inertia,
        gear_ratio=gear_ratio,
        srdf=srdf,
        argument_label=_argument_label,
    )
    if package_dirs is None:
        dirs = tuple(str(p) for p in (path.parent, *path.parent.parents[:3]))
    elif isinstance(package_dirs, (str, Path)):
        dirs = (str(package_dirs),)
    else:
        dirs = tuple(str(p) for p in package_dirs)
    return Robot(
        name=name or tree.name,
        model=model,
        joint_names=names,
        continuous=[j.type == "continuous" for j in chain],
        rotor=rotor,
        urdf_path=path.resolve(),
        package_dirs=dirs,
        locked={full.names[i]: float(lock.get(full.names[i], 0.0)) for i in locked_ids},
        base=base,
        tip=tip,
        full_model=full,
        urdf_xml=xml,
        locked_ids=locked_ids,
        q_reference=q_ref,
    )
