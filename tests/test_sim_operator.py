"""The simulated operator: spring-damper towards the intent, saturation, reaction delay,
tremor, enabling input and save button, determinism — against a scripted fake robot."""

import numpy as np
import pytest

from qp_cobot.sim.operator import (
    Grab,
    Hold,
    OperatorParams,
    Push,
    Reach,
    Release,
    SimOperator,
    Wait,
)
from qp_cobot.skills.guide import EnablingInput

DT = 0.008


class FakeRobot:
    """Stands in for SimBackend: a TCP pose we move by hand, records applied wrenches."""

    def __init__(self):
        self.T = np.eye(4)
        self.applied = []

    def truth_tcp_pose(self):
        return self.T.copy()

    def apply_wrench(self, force_world, torque_world=None, point_world=None):
        self.applied.append((np.asarray(force_world, float).copy(),
                             np.zeros(3) if torque_world is None else np.asarray(torque_world)))

    def clear_wrench(self):
        self.applied.append((np.zeros(3), np.zeros(3)))


def _run(op, robot, seconds, move=None):
    forces = []
    for k in range(round(seconds / DT)):
        t = k * DT
        if move is not None:
            move(robot, t)
        op.step(t)
        forces.append(robot.applied[-1][0])
    return np.asarray(forces)


def _target(x):
    T = np.eye(4)
    T[0, 3] = x
    return T


def test_force_saturates_and_the_hand_lets_go_on_release():
    robot = FakeRobot()
    en = EnablingInput()
    p = OperatorParams(tremor_force=0.0, seed=1)
    op = SimOperator(robot, en, [Grab(), Reach(T_target=_target(1.0), speed=2.0, accel=5.0,
                                               timeout=0.5), Release(0.5)], p)
    f = _run(op, robot, 3.0)
    assert en.held is False and op.done
    assert np.linalg.norm(f, axis=1).max() == pytest.approx(40.0)   # 1 m away: saturated
    assert np.all(f[-10:] == 0.0)
    kinds = [k for _t, k, _l in op.events]
    assert kinds == ["enable", "reach timeout", "release"]


def test_reaction_delay_and_spring():
    """The robot jumps 10 mm at t = 1 s: the operator's force changes 150 ms later, by
    K·10 mm (the intent stays put)."""
    robot = FakeRobot()
    p = OperatorParams(tremor_force=0.0, damping=0.0, seed=0)
    op = SimOperator(robot, EnablingInput(), [Grab(), Hold(_target(0.0), duration=100.0)], p)

    def move(r, t):
        r.T = _target(0.01 if t >= 1.0 - 1e-9 else 0.0)

    f = _run(op, robot, 2.0, move)
    t = np.arange(len(f)) * DT
    changed = t[np.abs(f[:, 0]) > 1e-6]
    assert changed[0] == pytest.approx(1.0 + p.delay, abs=DT + 1e-9)
    assert f[-1, 0] == pytest.approx(-p.stiffness * 0.01)


def test_tremor_is_band_limited_with_the_given_rms_and_seeded():
    def forces(seed):
        robot = FakeRobot()
        op = SimOperator(robot, EnablingInput(), [Grab(), Hold(duration=100.0)],
                         OperatorParams(seed=seed))
        return _run(op, robot, 20.0)

    f0, f0b, f1 = forces(0), forces(0), forces(1)
    assert np.array_equal(f0, f0b)                         # deterministic
    assert not np.allclose(f0, f1)
    rms = np.sqrt(np.mean(f0 ** 2, axis=0))
    assert np.all(np.abs(rms - 0.5) < 0.1)
    spec = np.abs(np.fft.rfft(f0[:, 0])) ** 2
    freq = np.fft.rfftfreq(len(f0), DT)
    band = (freq >= 5.5) & (freq <= 12.5)
    assert spec[band].sum() / spec.sum() > 0.95


def test_push_is_calibrated_and_ramped_and_save_fires_when_still():
    robot = FakeRobot()
    saved = []
    op = SimOperator(robot, EnablingInput(),
                     [Wait(0.1), Push(force=[0, 5.0, 0], duration=0.5, ramp=0.1, measure=True),
                      Grab(), Reach(T_target=np.eye(4), save=True, label="here", dwell=0.1)],
                     OperatorParams(seed=0), on_save=saved.append)
    f = _run(op, robot, 2.0)
    t = np.arange(len(f)) * DT
    m = (t > 0.25) & (t < 0.55)
    assert np.allclose(f[m], [0, 5.0, 0])                  # exact, no tremor
    assert 0 < f[np.argmin(np.abs(t - 0.15)), 1] < 5.0     # rising
    assert op.pushes[0]["measure"] and op.pushes[0]["t1"] == pytest.approx(0.6, abs=DT)
    assert saved == ["here"] and op.done                    # robot still at the target
    with pytest.raises(ValueError, match="f_max"):
        OperatorParams(f_max=-1.0)
