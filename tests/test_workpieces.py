"""Work-piece scenes: the static variant (pieces as world geoms, built at their place)
behaves like the movable body the tests place, and refuses to move."""

import numpy as np
import pytest

from qp_cobot.config import load_robot_config
from qp_cobot.robot_model import RobotModel
from qp_cobot.sim import workpieces as W
from qp_cobot.sim.backend import SimBackend


def _press(be, wp, n=260):
    """The shoulder lowers the tool onto the work-piece, then holds: true contact force."""
    out = []
    v = np.zeros(be.cfg.nq)
    v[1] = 0.05
    for k in range(n):
        st = be.read_state()
        dq = v if k < 140 else np.zeros(be.cfg.nq)
        be.send(dq, st.q + dq * be.period)
        be.sync()
        out.append(wp.truth_contact_force())
    return np.array(out)


@pytest.mark.parametrize("kind", ["box", "door"])
def test_static_scene_equals_the_placed_body(kind):
    cfg = load_robot_config("ur5")
    model = RobotModel(cfg)
    T0 = model.fk(cfg.home)
    r = cfg.tool.ball_radius
    place = W.place_box if kind == "box" else W.place_door
    origin = (W.box_origin_for if kind == "box" else W.door_origin_for)(T0, r)
    moved = SimBackend(cfg, scene_files=[W.BOX_SCENE if kind == "box" else W.DOOR_SCENE],
                       seed=0)
    wp_m = place(moved, T0, r)
    static = SimBackend(cfg, scene_files=[W.static_scene(kind, origin)], seed=0)
    wp_s = place(static, T0, r)                     # already there: accepted, no-op
    assert wp_s.static and not wp_m.static and len(wp_s.geoms) == len(wp_m.geoms)
    assert np.allclose(wp_s.origin_world, wp_m.origin_world, atol=1e-12)
    gm = moved.data.geom_xpos[wp_m.geoms]
    gs = static.data.geom_xpos[wp_s.geoms]
    assert np.allclose(gm, gs, atol=1e-12)          # the same surface, in place
    fm, fs = _press(moved, wp_m), _press(static, wp_s)
    assert fm.max() > 10.0                          # [N] it did press on the work-piece
    assert np.allclose(fm, fs, atol=1e-6 * fm.max() + 1e-9)
    with pytest.raises(ValueError, match="static world geoms"):
        wp_s.place(origin + np.array([0.01, 0.0, 0.0]))
