"""Motion control for simulations: a smooth reference inside the joint limits and computed torque.

The paper assumes the arm moves under some motion control with `||qd|| <= alpha`
in the absence of faults. `SineReference.random` builds a sum of sines that
starts at rest at `q0`, stays inside the joint limits and whose speed bound is
`margin * alpha`; `ComputedTorque` tracks it with the plant's own exact model,
so the fault-free error dynamics are linear and the bound holds with room for
the zero-order hold and noise. Any callable `(t, q, v) -> tau_m` is a
controller too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._checks import check_vector, positive
from ..exceptions import InputError
from ..model.robot import Robot
from .plant import Plant

#: A controller: `(t [s], q (n,) [rad], v (n,) [rad/s]) -> tau_m (n,)` [N m], joint side.
Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class SineReference:
    """Smooth joint reference `q_r(t) = q0 + sum_m a_m (1 - cos(w_m t))`, joint by joint.

    It starts at rest (`q_r(0) = q0`, `qd_r(0) = 0`) and its speed is bounded
    by `speed_bound = || sum_m |a_m| w_m ||`.

    Attributes:
        q0: (n,) start [rad].
        amplitude: (n, m) amplitudes `a` [rad].
        omega: (n, m) angular frequencies `w` [rad/s].
    """

    q0: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray

    def __post_init__(self) -> None:
        q0 = np.asarray(self.q0, dtype=float)
        a = np.asarray(self.amplitude, dtype=float)
        w = np.asarray(self.omega, dtype=float)
        if q0.ndim != 1 or a.ndim != 2 or a.shape[0] != q0.size or w.shape != a.shape:
            raise InputError(
                f"`q0` (n,), `amplitude` and `omega` (n, m) do not fit: {q0.shape}, {a.shape}, {w.shape}"
            )
        for name, x in (("q0", q0), ("amplitude", a), ("omega", w)):
            if not np.all(np.isfinite(x)):
                raise InputError(f"`{name}` must be finite, got {x}")
        object.__setattr__(self, "q0", q0)
        object.__setattr__(self, "amplitude", a)
        object.__setattr__(self, "omega", w)

    @property
    def speed_bound(self) -> float:
        """Bound of `||qd_r(t)||` over all t [rad/s]."""
        return float(np.linalg.norm(np.sum(np.abs(self.amplitude * self.omega), axis=1)))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference at time `t` [s]: `(q_r [rad], qd_r [rad/s], qdd_r [rad/s^2])`, each (n,)."""
        return self._evaluate(np.asarray(t, dtype=float))

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference at times `t` (K,) [s]: `(q_r, qd_r, qdd_r)`, each (K, n)."""
        return self._evaluate(np.asarray(t, dtype=float).reshape(-1, 1, 1))

    def _evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        wt = self.omega * t
        c = np.cos(wt)
        a = self.amplitude
        aw = a * self.omega
        q = self.q0 + (a - a * c).sum(axis=-1)
        qd = (aw * np.sin(wt)).sum(axis=-1)
        qdd = (aw * self.omega * c).sum(axis=-1)
        return q, qd, qdd

    @classmethod
    def random(
        cls,
        robot: Robot,
        *,
        q0: np.ndarray | None = None,
        alpha: float = 0.1,
        rng: np.random.Generator | int = 0,
        harmonics: int = 3,
        margin: float = 0.8,
        omega_range: tuple[float, float] = (0.5, 3.0),
    ) -> SineReference:
        """A random sum of sines from `q0` with `||qd_r|| <= margin * alpha`, inside the joint limits.

        Each joint moves away from its nearer limit and uses at most 90 % of
        the room towards the other; the amplitudes are scaled down together
        until both the speed bound and the room hold.

        Args:
            robot: the robot (joint limits).
            q0: (n,) start [rad] (default `robot.neutral()`); must be inside the limits.
            alpha: velocity bound of the paper [rad/s].
            rng: random generator or seed.
            harmonics: number of sines per joint.
            margin: fraction of `alpha` used by the reference, in (0, 1].
            omega_range: range of the angular frequencies [rad/s].

        Returns:
            The reference.
        """
        alpha = positive(alpha, "alpha")
        if not 0 < float(margin) <= 1:
            raise InputError(f"`margin` must be in (0, 1], got {margin}")
        if not (isinstance(harmonics, int) and harmonics >= 1):
            raise InputError(f"`harmonics` must be a positive int, got {harmonics!r}")
        lo_w, hi_w = (positive(w, "omega_range") for w in omega_range)
        if hi_w < lo_w:
            raise InputError(f"`omega_range` must be (low, high), got {omega_range}")
        q0 = robot.neutral() if q0 is None else check_vector(q0, robot.n, "q0")
        lo, hi = robot.limits.lower, robot.limits.upper
        outside = (q0 < lo) | (q0 > hi)
        if np.any(outside):
            k = int(np.flatnonzero(outside)[0])
            raise InputError(
                f"`q0` is outside the joint limits at {robot.joint_names[k]}: "
                f"{q0[k]} not in [{lo[k]}, {hi[k]}]"
            )
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        n = robot.n
        omega = gen.uniform(lo_w, hi_w, (n, harmonics))
        raw = gen.uniform(0.5, 1.0, (n, harmonics))
        up, down = hi - q0, q0 - lo
        direction = np.where(up >= down, 1.0, -1.0)
        room = np.where(up >= down, up, down)
        speed = float(np.linalg.norm(np.sum(raw * omega, axis=1)))
        scale = margin * alpha / speed
        excursion = 2.0 * raw.sum(axis=1)
        scale = min(scale, float(np.min(0.9 * room / excursion)))
        return cls(q0=q0, amplitude=direction[:, None] * raw * scale, omega=omega)


class ComputedTorque:
    """Computed-torque PD: `tau_m = M (qdd_r + kd (qd_r - qd) + kp (q_r - q)) + C qd + g`.

    Uses the plant's own exact model (Pinocchio RNEA), so without faults,
    noise and sampling the tracking error obeys `e'' + kd e' + kp e = 0`.

    Attributes:
        plant: the plant whose model is inverted.
        reference: callable `t -> (q_r, qd_r, qdd_r)`, e.g. a `SineReference`.
        kp: (n,) position gains [1/s^2].
        kd: (n,) velocity gains [1/s].
    """

    def __init__(
        self,
        plant: Plant,
        reference: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]],
        *,
        kp: float | np.ndarray = 100.0,
        kd: float | np.ndarray = 20.0,
    ) -> None:
        n = plant.robot.n
        gains = []
        for name, g in (("kp", kp), ("kd", kd)):
            arr = np.broadcast_to(np.asarray(g, dtype=float), (n,)) if np.ndim(g) == 0 else np.asarray(g)
            arr = check_vector(arr, n, name)
            if np.any(arr < 0):
                raise InputError(f"`{name}` must be >= 0, got {arr}")
            gains.append(arr.copy())
        self.plant = plant
        self.reference = reference
        self.kp, self.kd = gains

    def __repr__(self) -> str:
        return f"ComputedTorque({self.plant!r}, kp={self.kp.tolist()}, kd={self.kd.tolist()})"

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Motor torque at time `t` [s] and state `q` [rad], `v` [rad/s]: (n,) [N m], joint side."""
        q_r, qd_r, qdd_r = self.reference(t)
        a = qdd_r + self.kd * (qd_r - v) + self.kp * (q_r - q)
        return self.plant.rnea(q, v, a)
