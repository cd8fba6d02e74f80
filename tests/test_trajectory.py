"""JointPTP / CartesianPTP: endpoints, limits at 1 ms sampling, durations, twist vs pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qp_cobot.trajectory import CartesianPTP, JointPTP, TrajectoryError

DT = 1e-3           # [s] sampling of the limit checks
TOL = 0.03          # relative tolerance on limits (finite differences straddle switch times)


def _times(duration: float) -> np.ndarray:
    return np.append(np.arange(0.0, duration, DT), duration)


def _pose(rng: np.random.Generator, scale: float = 0.5) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-scale, scale, 3)
    return T


def _log_so3(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


# --------------------------------------------------------------------------- JointPTP


def _joint_case(seed: int):
    rng = np.random.default_rng(seed)
    n = 6
    q0, q1 = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    v_max, a_max, j_max = rng.uniform(0.5, 2, n), rng.uniform(1, 5, n), rng.uniform(5, 50, n)
    return q0, q1, v_max, a_max, j_max


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_joint_endpoints_and_limits(seed):
    q0, q1, v_max, a_max, j_max = _joint_case(seed)
    traj = JointPTP(q0, q1, v_max, a_max, j_max)
    assert traj.duration > 0
    q, dq, ddq = traj.sample(0.0)
    np.testing.assert_allclose(q, q0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dq, 0, atol=1e-9)
    for t in (traj.duration, traj.duration + 1.0):          # reached and clamped past the end
        q, dq, ddq = traj.sample(t)
        np.testing.assert_allclose(q, q1, rtol=0, atol=1e-9)
        np.testing.assert_allclose(dq, 0, atol=1e-9)
        np.testing.assert_allclose(ddq, 0, atol=1e-9)
    np.testing.assert_allclose(traj.sample(traj.duration - 1e-9)[0], q1, rtol=0, atol=1e-8)
    np.testing.assert_allclose(traj.sample(-1.0)[0], q0, rtol=0, atol=0)   # clamped before
    with pytest.raises(ValueError, match="NaN"):
        traj.sample(float("nan"))

    ts = _times(traj.duration)
    Q, dQ, ddQ = (np.array(x) for x in zip(*(traj.sample(t) for t in ts), strict=True))
    assert np.all(np.abs(dQ) <= v_max * (1 + 1e-9))
    assert np.all(np.abs(ddQ) <= a_max * (1 + 1e-9))
    h = np.diff(ts)[:, None]
    # finite differences of the sampled positions respect the limits too
    assert np.all(np.abs(np.diff(Q, axis=0) / h) <= v_max * (1 + TOL))
    assert np.all(np.abs(np.diff(dQ, axis=0) / h) <= a_max * (1 + TOL))
    assert np.all(np.abs(np.diff(ddQ, axis=0) / h) <= j_max * (1 + TOL))
    # and agree with the sampled derivatives (midpoint rule)
    np.testing.assert_allclose(np.diff(Q, axis=0) / h, (dQ[1:] + dQ[:-1]) / 2, atol=1e-5)
    # time-optimal: some joint saturates velocity or acceleration limits
    assert np.max(np.abs(dQ) / v_max) > 0.99 or np.max(np.abs(ddQ) / a_max) > 0.99


def test_joint_initial_state_and_requested_duration():
    q0, q1, v_max, a_max, j_max = _joint_case(3)
    dq0 = 0.5 * v_max * np.sign(q1 - q0)
    ddq0 = -0.2 * a_max
    fastest = JointPTP(q0, q1, v_max, a_max, j_max, dq0=dq0, ddq0=ddq0)
    _, dq, ddq = fastest.sample(0.0)
    np.testing.assert_allclose(dq, dq0, atol=1e-9)
    np.testing.assert_allclose(ddq, ddq0, atol=1e-9)
    np.testing.assert_allclose(fastest.trajectory.at_time(1e-6)[1], dq0, atol=1e-4)

    slow = JointPTP(q0, q1, v_max, a_max, j_max, dq0=dq0, ddq0=ddq0,
                    duration=2 * fastest.duration)
    assert slow.duration >= 2 * fastest.duration - 1e-12
    assert slow.duration == pytest.approx(2 * fastest.duration, rel=1e-9)
    np.testing.assert_allclose(slow.sample(slow.duration)[0], q1, atol=1e-9)
    short = JointPTP(q0, q1, v_max, a_max, j_max, dq0=dq0, ddq0=ddq0, duration=1e-3)
    assert short.duration == pytest.approx(fastest.duration, rel=1e-9)   # never faster


def test_joint_zero_motion():
    q = np.array([0.1, -0.2, 0.3])
    still = JointPTP(q, q, 1.0, 2.0, 10.0)
    assert still.duration == 0.0
    np.testing.assert_array_equal(still.sample(0.5)[0], q)
    waiting = JointPTP(q, q, 1.0, 2.0, 10.0, duration=1.5)
    assert waiting.duration == pytest.approx(1.5)
    q_mid, dq_mid, _ = waiting.sample(0.7)
    np.testing.assert_allclose(q_mid, q, atol=1e-12)
    np.testing.assert_allclose(dq_mid, 0, atol=1e-12)


@pytest.mark.parametrize(("kwargs", "argument"), [
    ({"q1": [0.0, np.nan, 0.0]}, "q1"),
    ({"q0": [0.0, 0.0]}, "q0"),                  # then q1 has the wrong length
    ({"q0": [[0.0, 0.0, 0.0]]}, "q0"),
    ({"v_max": 0.0}, "v_max"),
    ({"a_max": [1.0, 2.0]}, "a_max"),
    ({"j_max": -5.0}, "j_max"),
    ({"j_max": np.inf}, "j_max"),
    ({"dq0": [0.0, 0.0]}, "dq0"),
    ({"ddq0": [0.0, np.inf, 0.0]}, "ddq0"),
    ({"duration": -1.0}, "duration"),
    ({"duration": np.nan}, "duration"),
    ({"v_max": "fast"}, "v_max"),
])
def test_joint_bad_input(kwargs, argument):
    args = {"q0": [0.0, 0.0, 0.0], "q1": [1.0, 1.0, 1.0], "v_max": 1.0, "a_max": 2.0,
            "j_max": 10.0}
    args.update(kwargs)
    expected = "q1" if argument == "q0" and kwargs["q0"] == [0.0, 0.0] else argument
    with pytest.raises(TrajectoryError, match=rf"^{expected}: .*ErrorInvalidInput") as info:
        JointPTP(**args)
    assert info.value.argument == expected
    assert int(info.value.result) == -100


# --------------------------------------------------------------------------- CartesianPTP

LIMITS = {"v_lin": 0.25, "a_lin": 1.0, "j_lin": 8.0, "w_ang": 1.0, "dw_ang": 3.0, "j_ang": 20.0}


def _cart_samples(traj: CartesianPTP, ts: np.ndarray):
    Ts, twists, accs = zip(*(traj.sample(t) for t in ts), strict=True)
    return np.array(Ts), np.array(twists), np.array(accs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cartesian_endpoints_path_and_limits(seed):
    rng = np.random.default_rng(seed)
    T0, T1 = _pose(rng), _pose(rng)
    traj = CartesianPTP(T0, T1, **LIMITS)
    assert traj.duration > 0
    np.testing.assert_allclose(traj.sample(0.0)[0], T0, rtol=0, atol=1e-9)
    for t in (traj.duration, traj.duration + 2.0):
        T, twist, acc = traj.sample(t)
        np.testing.assert_allclose(T, T1, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(twist, 0)
        np.testing.assert_array_equal(acc, 0)
    np.testing.assert_allclose(traj.sample(traj.duration - 1e-9)[0], T1, rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="NaN"):
        traj.sample(float("nan"))

    ts = _times(traj.duration)
    Ts, twists, accs = _cart_samples(traj, ts)
    # the origin stays on the segment p0 → p1 and moves forward; the rotation stays proper
    p0, p1 = T0[:3, 3], T1[:3, 3]
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    along = (Ts[:, :3, 3] - p0) @ u
    np.testing.assert_allclose(Ts[:, :3, 3], p0 + along[:, None] * u, atol=1e-12)
    assert np.all(np.diff(along) >= -1e-12) and along[-1] == pytest.approx(traj.length)
    for R in Ts[::100, :3, :3]:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    # limits on speed, acceleration, jerk (norms, world frame)
    h = np.diff(ts)[:, None]
    v, w = np.linalg.norm(twists[:, :3], axis=1), np.linalg.norm(twists[:, 3:], axis=1)
    a, dw = np.linalg.norm(accs[:, :3], axis=1), np.linalg.norm(accs[:, 3:], axis=1)
    assert v.max() <= LIMITS["v_lin"] * (1 + 1e-9) and w.max() <= LIMITS["w_ang"] * (1 + 1e-9)
    assert a.max() <= LIMITS["a_lin"] * (1 + 1e-9) and dw.max() <= LIMITS["dw_ang"] * (1 + 1e-9)
    fd_v = np.linalg.norm(np.diff(Ts[:, :3, 3], axis=0) / h, axis=1)
    assert fd_v.max() <= LIMITS["v_lin"] * (1 + TOL)
    jerk = np.diff(accs, axis=0) / h
    assert np.linalg.norm(jerk[:, :3], axis=1).max() <= LIMITS["j_lin"] * (1 + TOL)
    assert np.linalg.norm(jerk[:, 3:], axis=1).max() <= LIMITS["j_ang"] * (1 + TOL)
    fd_acc = np.diff(twists, axis=0) / h
    assert np.linalg.norm(fd_acc[:, :3], axis=1).max() <= LIMITS["a_lin"] * (1 + TOL)
    assert np.linalg.norm(fd_acc[:, 3:], axis=1).max() <= LIMITS["dw_ang"] * (1 + TOL)
    # both profiles are synchronised: linear and angular motion start and end together
    moving = (v > 1e-9) & (w > 1e-9)
    assert moving[1:-1].all()


@pytest.mark.parametrize("seed", [0, 4])
def test_cartesian_twist_matches_pose_differences(seed):
    rng = np.random.default_rng(seed)
    T0, T1 = _pose(rng), _pose(rng)
    traj = CartesianPTP(T0, T1, **LIMITS)
    h = 1e-5
    for t in np.linspace(0.05, 0.95, 13) * traj.duration:
        T_a, twist_a, _ = traj.sample(t - h)
        T, twist, acc = traj.sample(t)
        T_b, twist_b, _ = traj.sample(t + h)
        v_fd = (T_b[:3, 3] - T_a[:3, 3]) / (2 * h)
        # ω in world axes: R(t) · Log(R(t)ᵀ R(t+h)) / h (body increment rotated to world)
        w_fd = T[:3, :3] @ _log_so3(T[:3, :3].T @ T_b[:3, :3]) / h
        w_fd_c = T[:3, :3] @ _log_so3(T_a[:3, :3].T @ T_b[:3, :3]) / (2 * h)
        np.testing.assert_allclose(twist[:3], v_fd, atol=1e-7)
        np.testing.assert_allclose(twist[3:], w_fd_c, atol=1e-7)
        np.testing.assert_allclose(twist[3:], w_fd, atol=1e-4)     # one-sided: O(h)
        np.testing.assert_allclose(acc, (twist_b - twist_a) / (2 * h), atol=1e-4)


def test_cartesian_requested_duration():
    rng = np.random.default_rng(5)
    T0, T1 = _pose(rng), _pose(rng)
    fastest = CartesianPTP(T0, T1, **LIMITS)
    slow = CartesianPTP(T0, T1, **LIMITS, duration=1.5 * fastest.duration)
    assert slow.duration >= 1.5 * fastest.duration - 1e-12
    assert slow.duration == pytest.approx(1.5 * fastest.duration, rel=1e-9)
    np.testing.assert_allclose(slow.sample(slow.duration)[0], T1, atol=1e-9)
    short = CartesianPTP(T0, T1, **LIMITS, duration=0.01)
    assert short.duration == pytest.approx(fastest.duration, rel=1e-9)


def test_cartesian_pure_translation_and_pure_rotation():
    rng = np.random.default_rng(6)
    T0 = _pose(rng)
    T1 = T0.copy()
    T1[:3, 3] += [0.3, -0.1, 0.2]
    shift = CartesianPTP(T0, T1, **LIMITS)
    assert shift.angle == pytest.approx(0, abs=1e-12) and shift.length > 0
    T, twist, _ = shift.sample(shift.duration / 2)
    np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-12)
    np.testing.assert_allclose(twist[3:], 0, atol=1e-12)
    np.testing.assert_allclose(shift.sample(shift.duration)[0], T1, atol=1e-9)

    T2 = T0.copy()
    T2[:3, :3] = Rotation.from_rotvec([0, 0, 3.0]).as_matrix() @ T0[:3, :3]    # ~172°
    turn = CartesianPTP(T0, T2, **LIMITS)
    assert turn.length == 0 and turn.angle == pytest.approx(3.0)
    np.testing.assert_allclose(turn.axis_world, [0, 0, 1], atol=1e-12)
    T, twist, _ = turn.sample(turn.duration / 2)
    np.testing.assert_allclose(T[:3, 3], T0[:3, 3], atol=1e-12)
    np.testing.assert_allclose(twist[:3], 0, atol=1e-12)
    np.testing.assert_allclose(turn.sample(turn.duration)[0], T2, atol=1e-9)


@pytest.mark.parametrize("duration", [None, 0.0, 1.25])
def test_cartesian_zero_motion(duration):
    T0 = _pose(np.random.default_rng(7))
    traj = CartesianPTP(T0, T0.copy(), **LIMITS, duration=duration)
    assert traj.length == 0 and traj.angle == pytest.approx(0, abs=1e-12)
    assert traj.duration == pytest.approx(duration or 0.0)
    for t in (0.0, 0.5 * traj.duration, traj.duration, traj.duration + 1.0):
        T, twist, acc = traj.sample(t)
        np.testing.assert_allclose(T, T0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(twist, 0, atol=1e-12)
        np.testing.assert_allclose(acc, 0, atol=1e-12)


def _not_rotation() -> np.ndarray:
    T = np.eye(4)
    T[0, 0] = 2.0
    return T


def _reflection() -> np.ndarray:
    T = np.eye(4)
    T[2, 2] = -1.0
    return T


@pytest.mark.parametrize(("kwargs", "argument"), [
    ({"T0": np.eye(3)}, "T0"),
    ({"T1": _not_rotation()}, "T1"),
    ({"T1": _reflection()}, "T1"),
    ({"T0": np.full((4, 4), np.nan)}, "T0"),
    ({"T1": np.eye(4) + np.diag([0, 0, 0, 1.0])}, "T1"),
    ({"v_lin": 0.0}, "v_lin"),
    ({"a_lin": np.nan}, "a_lin"),
    ({"j_lin": [1.0, 2.0]}, "j_lin"),
    ({"w_ang": -1.0}, "w_ang"),
    ({"dw_ang": np.inf}, "dw_ang"),
    ({"j_ang": None}, "j_ang"),
    ({"duration": -0.5}, "duration"),
])
def test_cartesian_bad_input(kwargs, argument):
    args = {"T0": np.eye(4), "T1": np.eye(4), **LIMITS}
    args["T1"][:3, 3] = [0.1, 0.0, 0.0]
    args.update(kwargs)
    with pytest.raises(TrajectoryError, match=rf"^{argument}: .*ErrorInvalidInput") as info:
        CartesianPTP(**args)
    assert info.value.argument == argument
