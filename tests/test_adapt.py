"""Shared adaptation (issue 6): pause on a backwards push, lateral impedance, re-fit."""

import numpy as np
import pytest

from qp_cobot.config import load_robot_config
from qp_cobot.robot_model import RobotModel
from qp_cobot.runtime import Runtime
from qp_cobot.scenarios.haptic import plate_scene, plate_support_poses, run_adaptation
from qp_cobot.sim.backend import SimBackend
from qp_cobot.skills.adapt import AdaptError, AdaptPath, SplinePath


@pytest.fixture(scope="module")
def paused():
    cfg = load_robot_config("ur5")
    model = RobotModel(cfg)
    be = SimBackend(cfg, scene_files=[plate_scene()], seed=0)
    T = plate_support_poses(be, xy=((0.46, 0.08), (0.50, 0.10)))
    path = SplinePath.through(T)
    rt = Runtime(be, model=model)
    ph = run_adaptation(rt, be, path, [17.5], "plate", contour=None, speed=0.008,
                        pushback=[(1.5, 3.0)])
    return ph


def test_backwards_push_pauses_progress(paused):
    a = paused.skill.rec.arrays()
    t = a["t"] - a["t"][0]
    during = (t > 2.0) & (t < 2.9)        # the push began at 1.5 s: filter + ramp settled
    assert a["paused"][during].all()
    assert np.ptp(a["s"][during]) < 0.2e-3                     # s held: < 0.2 mm
    after = t > 3.8
    assert a["ds"][after].max() == pytest.approx(0.008, abs=1e-4)   # and resumes
    assert paused.skill.s == pytest.approx(paused.skill.path.length)
    assert paused.figures["pause_time_s"] > 0.8


def test_adaptation_keeps_contact_and_refits(paused):
    f = paused.figures
    assert f["force_rms_n"] <= 1.5 and f["force_min_n"] > 2.0
    new = paused.path_out
    assert new.length == pytest.approx(paused.skill.path.length, abs=2e-3)
    assert new.residual_rms_mm < 0.2
    assert paused.run.limit_violations == 0


def test_bad_adaptation_parameters():
    T = np.eye(4)
    T2 = np.eye(4)
    T2[0, 3] = 0.05
    path = SplinePath.through([T, T2])
    with pytest.raises(AdaptError, match="speed"):
        AdaptPath(path, speed=0.0)
    with pytest.raises(AdaptError, match="above the contact cap"):
        AdaptPath(path, forces=[100.0])
    with pytest.raises(AdaptError, match="fewer than 2"):
        SplinePath.through([T])
