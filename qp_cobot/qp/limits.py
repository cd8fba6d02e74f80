"""QP limits: hard constraints on q̇ for one cycle of length dt (SPEC §3).

Joint limits are boxes lb ≤ q̇ ≤ ub; the controller intersects them in priority order
(acceleration, then velocity, then position), so the box is never empty: a bound that
cannot be met this cycle (e.g. a joint already outside its range, moving outwards) is
clipped to the nearest value the higher-priority limits allow — the robot brakes as hard
as allowed and recovers inwards instead of the QP going infeasible.

Cartesian limits return inequality rows lo ≤ A q̇ ≤ hi.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..robot_model import RobotModel

INF = 1e30   # DAQP treats |b| ≥ 1e30 as unbounded


class Limit:
    name = "limit"
    priority = 10       # box limits only: lower number wins a conflict
    box = False
    is_cap = False      # a norm cap solved by polytope + blend (TcpSpeedLimit)

    def __init__(self):
        self.active = False        # set by the controller after each solve
        self.activity: str = ""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class JointVelocityLimit(Limit):
    """|q̇_j| ≤ v_max_j [rad/s]."""

    name = "joint_velocity"
    priority = 1
    box = True

    def __init__(self, v_max: np.ndarray):
        super().__init__()
        self.v_max = np.asarray(v_max, dtype=float)
        self._lb = -self.v_max

    def bounds(self, model, q, dq_prev, dt):
        return self._lb, self.v_max

    def __repr__(self) -> str:
        return f"JointVelocityLimit(v_max={np.round(self.v_max, 3).tolist()})"


class JointAccelerationLimit(Limit):
    """|q̇_j − q̇_prev_j| ≤ a_max_j·dt, q̇_prev the previous command [rad/s]."""

    name = "joint_acceleration"
    priority = 0
    box = True

    def __init__(self, a_max: np.ndarray):
        super().__init__()
        self.a_max = np.asarray(a_max, dtype=float)

    def bounds(self, model, q, dq_prev, dt):
        step = self.a_max * dt
        return dq_prev - step, dq_prev + step

    def __repr__(self) -> str:
        return f"JointAccelerationLimit(a_max={np.round(self.a_max, 3).tolist()})"


class JointPositionLimit(Limit):
    """q_min ≤ q + q̇·dt ≤ q_max, and a braking bound so the robot can always stop in range.

    Inside the range, with distance d = q_max − q ≥ 0 to the upper limit:
        q̇ ≤ min(d/dt, −a·dt/2 + sqrt((a·dt/2)² + 2·a·d))
    the second term is the largest speed from which decelerating at a (one step of a·dt
    per cycle) stops before the limit; the set it defines is invariant under those
    decelerations, so the QP stays feasible cycle after cycle. Outside the range the joint
    must move back inwards at up to ``recovery_speed`` [rad/s] (mirror for q_min).
    """

    name = "joint_position"
    priority = 2
    box = True

    def __init__(self, q_min, q_max, a_max=None, recovery_speed: float = 0.1):
        super().__init__()
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.a_max = None if a_max is None else np.asarray(a_max, dtype=float)
        self.recovery_speed = recovery_speed
        self._dt = None

    def _constants(self, dt):
        if self._dt != dt:
            self._dt = dt
            a = self.a_max if self.a_max is not None else np.full_like(self.q_max, 1e12)
            self._h = 0.5 * a * dt                 # [rad/s]
            self._h2 = self._h * self._h
            self._two_a = 2.0 * a
            self._d_near = a * dt * dt             # [rad] below this d/dt is the tighter bound

    def bounds(self, model, q, dq_prev, dt):
        self._constants(dt)
        d_up = self.q_max - q          # [rad] ≥ 0 inside
        d_lo = q - self.q_min          # [rad] ≥ 0 inside
        near = min(d_up.min(), d_lo.min()) < self._d_near.max()
        if near:
            d_up_c = np.maximum(d_up, 0.0)
            d_lo_c = np.maximum(d_lo, 0.0)
        else:
            d_up_c, d_lo_c = d_up, d_lo
        h = self._h
        ub = np.sqrt(self._h2 + self._two_a * d_up_c) - h
        lb = h - np.sqrt(self._h2 + self._two_a * d_lo_c)
        if not near:
            return lb, ub
        ub = np.minimum(ub, d_up / dt)
        lb = np.maximum(lb, -d_lo / dt)
        # outside: move back inwards, at most recovery_speed
        out_up = d_up < 0
        out_lo = d_lo < 0
        if out_up.any() or out_lo.any():
            ub = np.where(out_up, -np.minimum(self.recovery_speed, -d_up / dt), ub)
            lb = np.where(out_lo, np.minimum(self.recovery_speed, -d_lo / dt), lb)
            # a joint outside one side is free to move inwards
            lb = np.where(out_up, -INF, lb)
            ub = np.where(out_lo, INF, ub)
        return lb, ub

    def __repr__(self) -> str:
        return f"JointPositionLimit(braking={'on' if self.a_max is not None else 'off'})"


def _direction_set() -> np.ndarray:
    """26 unit directions (cube faces, edges, corners)."""
    D = [np.array(d, float) for d in itertools.product((-1, 0, 1), repeat=3) if any(d)]
    return np.array([d / np.linalg.norm(d) for d in D])


def _circumradius(D: np.ndarray) -> float:
    """Largest ‖v‖ over the polytope {v : D v ≤ 1} (vertex enumeration)."""
    best = 0.0
    for i, j, k in itertools.combinations(range(len(D)), 3):
        M = D[[i, j, k]]
        if abs(np.linalg.det(M)) < 1e-9:
            continue
        v = np.linalg.solve(M, np.ones(3))
        if np.all(D @ v <= 1 + 1e-9):
            best = max(best, float(np.linalg.norm(v)))
    return best


_DIRS = _direction_set()
_INNER = 1.0 / _circumradius(_DIRS)   # polytope scaled by this lies inside the unit ball


class TcpSpeedLimit(Limit):
    """‖v_tcp‖ ≤ v_max [m/s] (linear speed of a frame's origin, world frame).

    The ball is a second-order cone; the QP gets a 26-facet outer polytope D·J_v q̇ ≤ v_max
    plus one facet along last cycle's TCP velocity (tight in steady motion). If the QP's
    solution still exceeds v_max, the controller re-solves with the inner polytope
    (scaled by 1/circumradius, so it lies inside the ball) and blends the two solutions
    along the segment to the largest point inside the ball: exact, and every linear
    constraint holds on the segment by convexity.
    """

    name = "tcp_speed"
    is_cap = True

    def __init__(self, v_max: float, frame: str = "tcp"):
        super().__init__()
        if not v_max > 0:
            raise ValueError(f"TcpSpeedLimit: v_max must be > 0, got {v_max}")
        self.v_max = float(v_max)
        self.frame = frame
        self._fid = None
        self._dirs = np.vstack((_DIRS, np.zeros((1, 3))))
        self._lo = np.full(len(self._dirs), -INF)
        self.Jv = None
        self.speed = 0.0

    def rows(self, model: RobotModel, q, dq_prev, dt, inner: bool = False):
        if self._fid is None:
            self._fid = model.frame_id(self.frame)
        Jv = model.jacobian_world_aligned(self._fid)[:3]
        self.Jv = Jv
        v_prev = Jv @ dq_prev
        s = np.linalg.norm(v_prev)
        self._dirs[-1] = v_prev / s if s > 1e-9 else _DIRS[0]
        hi = np.full(len(self._dirs), self.v_max * (_INNER if inner else 1.0))
        return self._dirs @ Jv, self._lo, hi

    def may_bind(self, model, lb, ub) -> bool:
        """False when no q̇ in the box can reach v_max: the rows can be skipped."""
        if self._fid is None:
            self._fid = model.frame_id(self.frame)
        Jv = model.jacobian_world_aligned(self._fid)[:3]
        self.Jv = Jv
        # ‖J_v x‖ ≤ ‖J_v‖_F ‖x‖ with |x_j| ≤ max(|lb_j|, |ub_j|)
        x = np.maximum(np.abs(lb), np.abs(ub))
        flat = Jv.ravel()
        return (flat @ flat) * (x @ x) > self.v_max * self.v_max

    def exceeds(self, dq) -> bool:
        self.speed = float(np.linalg.norm(self.Jv @ dq))
        return self.speed > self.v_max * (1.0 + 1e-12)

    def blend(self, dq_in: np.ndarray, dq_out: np.ndarray) -> np.ndarray:
        """Largest s ∈ [0,1] with ‖J_v (dq_in + s (dq_out − dq_in))‖ ≤ v_max."""
        a0 = self.Jv @ dq_in
        d = self.Jv @ (dq_out - dq_in)
        A = d @ d
        B = 2.0 * (a0 @ d)
        C = a0 @ a0 - self.v_max ** 2
        if A < 1e-300:
            return dq_in
        disc = max(B * B - 4 * A * C, 0.0)
        s = (-B + np.sqrt(disc)) / (2 * A)
        s = min(max(s, 0.0), 1.0) * (1.0 - 1e-12)
        return dq_in + s * (dq_out - dq_in)

    def __repr__(self) -> str:
        return f"TcpSpeedLimit(v_max={self.v_max} m/s, frame={self.frame!r})"


class HalfSpaceWall(Limit):
    """Virtual wall nᵀ p ≤ d on a frame's origin (n unit normal pointing out, world).

    Row: nᵀ J_v q̇ ≤ gain·(d − nᵀ p)/dt, i.e. the wall is approached at most a fraction
    ``gain`` of the remaining distance per cycle; from outside the frame is pushed back
    at no more than ``recovery_speed`` [m/s].
    """

    name = "wall"

    def __init__(self, normal, offset: float, frame: str = "tcp", gain: float = 0.5,
                 recovery_speed: float = 0.02, name: str | None = None):
        super().__init__()
        n = np.asarray(normal, dtype=float)
        if np.linalg.norm(n) < 1e-9:
            raise ValueError("HalfSpaceWall: normal must be non-zero")
        self.normal = n / np.linalg.norm(n)
        self.offset = float(offset)
        self.frame = frame
        self.gain = gain
        self.recovery_speed = recovery_speed
        self.name = name or "wall"
        self._fid = None
        self.distance = np.inf

    def rows(self, model: RobotModel, q, dq_prev, dt, inner: bool = False):
        if self._fid is None:
            self._fid = model.frame_id(self.frame)
        Jv = model.jacobian_world_aligned(self._fid)[:3]
        p = model.data.oMf[self._fid].translation
        self.distance = self.offset - self.normal @ p        # [m] ≥ 0 inside
        hi = max(self.gain * self.distance / dt, -self.recovery_speed)
        return (self.normal @ Jv)[None, :], np.array([-INF]), np.array([hi])

    def __repr__(self) -> str:
        return f"HalfSpaceWall(n={np.round(self.normal, 3).tolist()}, d={self.offset})"
