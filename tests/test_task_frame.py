"""Task frame (Fig. 4.8): the compiled estimator step equals the Python equations."""

import copy

import numpy as np
import pytest

from qp_cobot.task_frame import TaskFrameError, TaskFrameEstimator


@pytest.mark.parametrize("blend", [0.0, 0.3])
def test_compiled_update_equals_python(blend):
    rng = np.random.default_rng(12)
    est = TaskFrameEstimator(np.array([0.0, 0.0, -1.0]), tau_n=0.03, f_min=4.0, blend=blend)
    ref = copy.deepcopy(est)
    p_end = np.array([0.2, 0.05, 0.0])
    for k in range(600):
        # contact (force against the normal, wandering), lost contact, end point on the
        # normal (the x hint is used), large jumps (the rate limit binds)
        f = rng.normal(scale=3.0, size=3) + (np.array([0, 0, 17.5]) if k % 50 < 40 else 0)
        if k % 97 == 0:
            f = rng.normal(scale=30.0, size=3)
        z_tool = np.array([0.0, 0.0, -1.0]) + rng.normal(scale=0.05, size=3)
        p = rng.normal(scale=0.05, size=3)
        pe = p + np.array([0.0, 0.0, 0.01]) if k % 61 == 0 else p_end
        use_force = k % 33 != 0
        R = est.update(f, z_tool, p, pe, 0.008, use_force=use_force)
        R_ref = ref._update_py(f, z_tool, p, pe, 0.008, use_force=use_force)
        assert np.allclose(R, R_ref, atol=1e-12) and np.allclose(est.z, ref.z, atol=1e-12)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_degenerate_cases_raise_the_named_error():
    est = TaskFrameEstimator(np.array([0.0, 0.0, 1.0]))
    with pytest.raises(TaskFrameError, match="no x hint"):      # end point on the normal
        est.update(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.zeros(3),
                   np.array([0.0, 0.0, 0.1]), 0.008)
    with pytest.raises(TaskFrameError, match="tool axis"):
        est.update(np.zeros(3), np.zeros(3), np.zeros(3), np.array([0.1, 0.0, 0.0]), 0.008)
