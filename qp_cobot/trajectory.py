"""Jerk-limited point-to-point motions on ruckig (time-optimal, computed offline).

:class:`JointPTP` moves all joints from q0 to q1 [rad], starting from (q̇0, q̈0) and ending
at rest, each joint within |q̇| ≤ v_max, |q̈| ≤ a_max, |q⃛| ≤ j_max; all joints start and
finish together (ruckig ``Synchronization.Time``).

:class:`CartesianPTP` moves a frame (e.g. the TCP) from pose T0 to T1 (4×4, world frame)
from rest to rest: its origin along the straight line p(t) = p0 + s(t)·u and its
orientation about one fixed axis, R(t) = R0·Exp(φ(t)·k) (the slerp from R0 to R1), where
  u = (p1 − p0)/|p1 − p0|,  s ∈ [0, |p1 − p0|]            [m]
  k φ_end = Log(R0ᵀ R1) (axis k in the T0 frame),  φ ∈ [0, φ_end], φ_end ∈ [0, π]  [rad]
s and φ are the two DoFs of one ruckig problem, synchronised to the same duration; the
limits apply to the path speed |v| = |ṡ| [m/s] and the angular speed |ω| = |φ̇| [rad/s]
(and their derivatives).

Invalid input raises :class:`TrajectoryError`, which names the argument and carries
ruckig's result code.
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory
from scipy.spatial.transform import Rotation

_OK = (Result.Working, Result.Finished)


class TrajectoryError(ValueError):
    """A trajectory cannot be computed.

    ``argument`` names the offending argument (None if ruckig failed on valid-looking
    input); ``result`` is ruckig's :class:`ruckig.Result` code (``ErrorInvalidInput`` for
    input rejected before calling ruckig).
    """

    def __init__(self, message: str, argument: str | None = None,
                 result: Result = Result.ErrorInvalidInput):
        self.argument = argument
        self.result = result
        where = f"{argument}: " if argument else ""
        super().__init__(f"{where}{message} (ruckig result {result.name} = {int(result)})")


# --------------------------------------------------------------------------- checks


def _vector(name: str, value, n: int | None = None) -> np.ndarray:
    """A finite 1-D float vector (of length n if given)."""
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"expected a vector of numbers, got {value!r}", name) from exc
    if v.ndim != 1 or v.size == 0:
        raise TrajectoryError(f"expected a non-empty 1-D vector, got shape {v.shape}", name)
    if n is not None and v.size != n:
        raise TrajectoryError(f"expected {n} values, got {v.size}", name)
    if not np.all(np.isfinite(v)):
        raise TrajectoryError(f"must be finite, got {v.tolist()}", name)
    return v


def _limit(name: str, value, n: int) -> np.ndarray:
    """A limit: a positive finite scalar (same for all DoFs) or vector of n."""
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"expected a positive number or {n} of them, got {value!r}",
                              name) from exc
    if v.ndim == 0:
        v = np.full(n, float(v))
    if v.shape != (n,):
        raise TrajectoryError(f"expected a scalar or {n} values, got shape {v.shape}", name)
    if not np.all(np.isfinite(v)) or not np.all(v > 0):
        raise TrajectoryError(f"must be finite and > 0, got {v.tolist()}", name)
    return v


def _duration(value) -> float | None:
    if value is None:
        return None
    try:
        d = float(value)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"expected a number of seconds, got {value!r}",
                              "duration") from exc
    if not math.isfinite(d) or d < 0:
        raise TrajectoryError(f"must be finite and >= 0, got {d}", "duration")
    return d


def _pose(name: str, value) -> np.ndarray:
    """A 4×4 homogeneous transform with an orthonormal, right-handed rotation."""
    try:
        T = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"expected a 4×4 matrix, got {value!r}", name) from exc
    if T.shape != (4, 4):
        raise TrajectoryError(f"expected a 4×4 homogeneous transform, got shape {T.shape}", name)
    if not np.all(np.isfinite(T)):
        raise TrajectoryError("must be finite", name)
    if not np.allclose(T[3], [0, 0, 0, 1], rtol=0, atol=1e-9):
        raise TrajectoryError(f"last row must be [0, 0, 0, 1], got {T[3].tolist()}", name)
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-6) or np.linalg.det(R) <= 0:
        raise TrajectoryError("rotation part is not a rotation matrix (RᵀR ≠ I or det ≤ 0)",
                              name)
    return T


def _solve(inp: InputParameter, dofs: int) -> Trajectory:
    """Offline time-optimal trajectory for ``inp``; TrajectoryError if ruckig fails."""
    traj = Trajectory(dofs)
    try:
        result = Ruckig(dofs).calculate(inp, traj)
    except RuckigError as exc:
        # the Python binding raises instead of returning the code: recover it from the text
        text = str(exc).strip()
        code = (Result.ErrorExecutionTimeCalculation if "step 1" in text
                else Result.ErrorSynchronizationCalculation if "step 2" in text
                else Result.ErrorInvalidInput)
        raise TrajectoryError(f"ruckig failed: {text.splitlines()[0]}", None, code) from exc
    if result not in _OK:
        raise TrajectoryError("ruckig failed", None, result)
    return traj


# --------------------------------------------------------------------------- joint space


class JointPTP:
    """Time-optimal jerk-limited joint motion q0 → q1 [rad], ending at rest.

    ``v_max`` [rad/s], ``a_max`` [rad/s²], ``j_max`` [rad/s³]: scalars or one per joint,
    finite and > 0. ``dq0`` [rad/s], ``ddq0`` [rad/s²]: the initial velocity and
    acceleration (default 0). ``duration`` [s]: the motion lasts at least this long
    (ruckig's ``minimum_duration``); ``.duration`` is max(time-optimal, requested).
    """

    def __init__(self, q0, q1, v_max, a_max, j_max, dq0=None, ddq0=None,
                 duration: float | None = None):
        self.q0 = _vector("q0", q0)
        n = self.n = self.q0.size
        self.q1 = _vector("q1", q1, n)
        self.v_max = _limit("v_max", v_max, n)
        self.a_max = _limit("a_max", a_max, n)
        self.j_max = _limit("j_max", j_max, n)
        self.dq0 = np.zeros(n) if dq0 is None else _vector("dq0", dq0, n)
        self.ddq0 = np.zeros(n) if ddq0 is None else _vector("ddq0", ddq0, n)
        requested = _duration(duration)

        inp = InputParameter(n)
        inp.current_position = self.q0.tolist()
        inp.current_velocity = self.dq0.tolist()
        inp.current_acceleration = self.ddq0.tolist()
        inp.target_position = self.q1.tolist()
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        inp.max_velocity = self.v_max.tolist()
        inp.max_acceleration = self.a_max.tolist()
        inp.max_jerk = self.j_max.tolist()
        inp.synchronization = Synchronization.Time
        if requested is not None:
            inp.minimum_duration = requested
        self.trajectory = _solve(inp, n)
        self.duration: float = float(self.trajectory.duration)     # [s]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q [rad], q̇ [rad/s], q̈ [rad/s²]) at time t [s] from the start.

        t is clamped to [0, duration]: before the start the initial state, from the end on
        exactly (q1, 0, 0).
        """
        if math.isnan(t):
            raise ValueError("JointPTP.sample: t is NaN")
        if t >= self.duration:
            return self.q1.copy(), np.zeros(self.n), np.zeros(self.n)
        if t <= 0.0:
            return self.q0.copy(), self.dq0.copy(), self.ddq0.copy()
        q, dq, ddq = self.trajectory.at_time(t)
        return np.array(q), np.array(dq), np.array(ddq)

    def __repr__(self) -> str:
        return f"JointPTP(n={self.n}, duration={self.duration:.4f} s)"


# --------------------------------------------------------------------------- Cartesian


class CartesianPTP:
    """Jerk-limited straight-line + slerp motion of a frame from T0 to T1 (world frame).

    Limits (finite, > 0): ``v_lin`` [m/s], ``a_lin`` [m/s²], ``j_lin`` [m/s³] on the
    path along the line; ``w_ang`` [rad/s], ``dw_ang`` [rad/s²], ``j_ang`` [rad/s³] on the
    rotation angle. Starts and ends at rest. ``duration`` [s] as for :class:`JointPTP`;
    a zero motion (T0 == T1) lasts 0 s, or ``duration`` if given.

    Attributes: ``length`` [m] = |p1 − p0|, ``angle`` [rad] = φ_end, ``u_world`` (unit
    direction of the line, 0 if length = 0), ``axis_world`` (unit rotation axis R0·k,
    0 if angle = 0), ``duration`` [s].
    """

    def __init__(self, T0, T1, v_lin, a_lin, j_lin, w_ang, dw_ang, j_ang,
                 duration: float | None = None):
        self.T0 = _pose("T0", T0)
        self.T1 = _pose("T1", T1)
        lin = [_limit(name, v, 1)[0] for name, v in
               (("v_lin", v_lin), ("a_lin", a_lin), ("j_lin", j_lin))]
        ang = [_limit(name, v, 1)[0] for name, v in
               (("w_ang", w_ang), ("dw_ang", dw_ang), ("j_ang", j_ang))]
        requested = _duration(duration)

        self.p0_world = self.T0[:3, 3].copy()
        d_world = self.T1[:3, 3] - self.p0_world
        self.length = float(np.linalg.norm(d_world))                       # [m]
        self.u_world = d_world / self.length if self.length > 0 else np.zeros(3)
        self.R0_world = self.T0[:3, :3].copy()
        rotvec_0 = Rotation.from_matrix(self.R0_world.T @ self.T1[:3, :3]).as_rotvec()
        self.angle = float(np.linalg.norm(rotvec_0))                       # [rad]
        k_0 = rotvec_0 / self.angle if self.angle > 0 else np.zeros(3)     # axis, T0 frame
        self.axis_world = self.R0_world @ k_0
        # Rodrigues: R(φ) = R0 (I + sin φ K + (1 − cos φ) K²), K = [k]×
        K = np.array([[0.0, -k_0[2], k_0[1]], [k_0[2], 0.0, -k_0[0]], [-k_0[1], k_0[0], 0.0]])
        self._R0K = self.R0_world @ K
        self._R0K2 = self.R0_world @ K @ K

        inp = InputParameter(2)
        inp.current_position = [0.0, 0.0]
        inp.current_velocity = [0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0]
        inp.target_position = [self.length, self.angle]
        inp.target_velocity = [0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0]
        inp.max_velocity = [lin[0], ang[0]]
        inp.max_acceleration = [lin[1], ang[1]]
        inp.max_jerk = [lin[2], ang[2]]
        inp.synchronization = Synchronization.Time
        if requested is not None:
            inp.minimum_duration = requested
        self.v_lin, self.a_lin, self.j_lin = lin
        self.w_ang, self.dw_ang, self.j_ang = ang
        self.trajectory = _solve(inp, 2)
        self.duration: float = float(self.trajectory.duration)             # [s]

    def progress(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """([s, φ], [ṡ, φ̇], [s̈, φ̈]) at time t [s], t clamped to [0, duration]."""
        if math.isnan(t):
            raise ValueError("CartesianPTP.progress: t is NaN")
        if t >= self.duration:
            return np.array([self.length, self.angle]), np.zeros(2), np.zeros(2)
        if t <= 0.0:
            return np.zeros(2), np.zeros(2), np.zeros(2)
        x, dx, ddx = self.trajectory.at_time(t)
        return np.array(x), np.array(dx), np.array(ddx)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T_world (4×4), twist_world (6,), acc_world (6,)) at time t [s] from the start.

        twist_world = [v; ω]: v [m/s] the velocity of the frame origin, ω [rad/s] the
        angular velocity, both in world axes (``world_aligned``, as in robot_model);
        acc_world = [v̇; ω̇] [m/s²; rad/s²]. t is clamped to [0, duration]; from the end on
        T_world is exactly T1 and twist, acc are 0.
        """
        if math.isnan(t):
            raise ValueError("CartesianPTP.sample: t is NaN")
        if t >= self.duration:
            return self.T1.copy(), np.zeros(6), np.zeros(6)
        if t <= 0.0:
            return self.T0.copy(), np.zeros(6), np.zeros(6)
        (s, phi), (ds, dphi), (dds, ddphi) = self.progress(t)
        T = np.eye(4)
        T[:3, :3] = self.R0_world + math.sin(phi) * self._R0K + (1.0 - math.cos(phi)) * self._R0K2
        T[:3, 3] = self.p0_world + s * self.u_world
        twist = np.concatenate((ds * self.u_world, dphi * self.axis_world))
        acc = np.concatenate((dds * self.u_world, ddphi * self.axis_world))
        return T, twist, acc

    def __repr__(self) -> str:
        return (f"CartesianPTP(length={self.length:.4f} m, angle={self.angle:.4f} rad, "
                f"duration={self.duration:.4f} s)")
