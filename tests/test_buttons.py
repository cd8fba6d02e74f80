"""Button panel (seed §3.4): the simulated buttons' force profile, the press skill
(3.11)–(3.12) with click detection, the teach-and-test job. Physical outcomes in simulation:
click forces [N] against the scene's ground truth, peak press force, limit violations."""

from __future__ import annotations

import csv
import json
import math

import mujoco
import numpy as np
import pytest

from qp_cobot.cli import main as cli_main
from qp_cobot.config import load_robot_config
from qp_cobot.program import load_program
from qp_cobot.runtime import Runtime
from qp_cobot.scenarios.buttons import (
    PEAK_LIMIT_N,
    TOLERANCE_N,
    _Observed,
    build_world,
    design_poses,
    run_buttons,
    write_reports,
)
from qp_cobot.sim import SimBackend
from qp_cobot.sim.buttons import BUTTON_PANEL_SCENE, N_BUTTONS, TRAVEL, ButtonPanel
from qp_cobot.skills.motion import CartesianMove
from qp_cobot.skills.press import PressButton, PressError, PressParams, estimate_click

CLICKS = (4.0, 4.7, 5.5, 6.2, 7.0, 7.8, 8.5, 9.3, 10.0)


@pytest.fixture(scope="module")
def ur5():
    return load_robot_config("ur5")


def _spring(panel: ButtonPanel, i: int) -> float:
    """[N] the spring force on button i's joint (passive force without the cap's gravcomp),
    positive pushing the cap up."""
    d = panel.data
    k = panel._dadr[i]
    return -float(d.qfrc_passive[k] - d.qfrc_gravcomp[k])


# ---------------------------------------------------------------------- the panel
def test_profile_displacement_gives_designed_force(ur5):
    """A known depression gives the designed force F_i·g(x): the preload 0.35 F taken up
    in the first 0.1 mm, the click force at 1.5 mm, 40 % after the snap (1.8 mm), 55 % at
    the 3 mm stop."""
    backend = SimBackend(ur5, scene_files=[BUTTON_PANEL_SCENE])
    with ButtonPanel(backend) as panel:
        assert np.allclose(panel.click_forces_n, CLICKS)
        assert panel.profile.x_click == pytest.approx(1.5e-3)
        d = panel.data
        for i in (0, 4, 8):
            F = CLICKS[i]
            for x, ratio in ((0.0, 0.0), (0.05e-3, 0.175), (0.1e-3, 0.35), (0.8e-3, 0.675),
                             (1.5e-3, 1.0), (1.65e-3, 0.70), (1.8e-3, 0.40), (3.0e-3, 0.55)):
                d.qpos[panel._qadr] = 0.0
                d.qpos[panel._qadr[i]] = x
                d.qvel[:] = 0.0
                panel.forward()
                assert _spring(panel, i) == pytest.approx(F * ratio, abs=1e-9)
                assert panel.spring_force(i, x) == pytest.approx(F * ratio, abs=1e-9)
        # the forces exist only while the panel is active
        panel.close()
        mujoco.mj_forward(backend.model, d)          # x = 3 mm, but no panel forces now
        assert _spring(panel, 8) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("i", [0, 8])
def test_snap_happens_at_the_click_force_and_bottoms_out(ur5, i):
    """Pushing the cap with a slowly rising force (2 N/s): it follows the rising branch,
    snaps through when the push passes the click force, and stops at the hard stop."""
    backend = SimBackend(ur5, scene_files=[BUTTON_PANEL_SCENE])
    panel = ButtonPanel(backend)
    m, d = backend.model, backend.data
    body = panel.body_ids[i]
    dt = m.opt.timestep
    rate = 2.0                                  # [N/s]
    F_snap = None
    x_at = {}
    with panel.scoped():
        for k in range(int(15.0 / rate / dt)):
            F = rate * k * dt
            d.xfrc_applied[body, 2] = -F
            mujoco.mj_step(m, d)
            x = panel.truth_depression(i)
            for probe in (0.5, 0.8):            # on the rising branch: x = g⁻¹(F / F_i)
                if probe * CLICKS[i] <= F and probe not in x_at:
                    x_at[probe] = x
            if F_snap is None and x > panel.profile.x_click + 0.2e-3:
                F_snap = F
    F_i = CLICKS[i]
    assert F_snap == pytest.approx(F_i, abs=0.03)
    # rising branch 0.35 → 1.0 over 0.1 → 1.5 mm: g(x) = 0.35 + 0.65 (x − 0.1 mm) / 1.4 mm
    for probe, x in x_at.items():
        assert x == pytest.approx(0.1e-3 + (probe - 0.35) / 0.65 * 1.4e-3, abs=0.05e-3)
    x_end = panel.truth_depression(i)           # at 15 N: bottomed out at the hard stop
    assert TRAVEL - 0.05e-3 <= x_end <= TRAVEL + 0.4e-3


def test_button_forces_are_scoped_to_their_backend(ur5):
    """The passive callback is installed only while the panel's backend steps: another
    model compiles and another world steps without button forces; close() restores."""
    a = SimBackend(ur5, scene_files=[BUTTON_PANEL_SCENE])
    panel = ButtonPanel(a)
    assert mujoco.get_mjcb_passive() is None
    b = SimBackend(ur5, scene_files=[BUTTON_PANEL_SCENE])     # compiles fine meanwhile
    for be in (a, b):
        for _ in range(3):
            be.send(np.zeros(ur5.nq), ur5.home)
            be.sync()
        assert mujoco.get_mjcb_passive() is None
    j = panel._qadr[4]
    for be in (a, b):                 # hold button 4 down by 1 mm in both worlds, let go
        be.data.qpos[j] = 1e-3
        for _ in range(5):
            be.send(np.zeros(ur5.nq), ur5.home)
            be.sync()
    assert abs(a.data.qpos[j]) < 0.3e-3            # its spring pushed it back up
    assert b.data.qpos[j] == pytest.approx(1e-3, abs=1e-6)   # no spring in the other world
    panel.close()
    assert "sync" not in a.__dict__ and not panel.active


# ---------------------------------------------------------------------- the estimator
def test_estimate_click_synthetic():
    """Rise at 2.5 N/s, snap to 40 %, 0.1 N noise at 100 Hz: the interpolated peak is
    within 0.15 N; a force that only rises has no click."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 2.3, 0.01)
    errs = []
    for _ in range(200):
        F = rng.uniform(4.0, 10.0)
        tp = 2.0 + rng.uniform(0.0, 0.01)
        f = np.where(t < tp, F - 2.5 * (tp - t),
                     F - 0.6 * F * (1 - np.exp(-(((t - tp) / 0.04) ** 2))))
        f = f + 0.1 * rng.standard_normal(t.size)
        e = estimate_click(t, f, i_end=int(np.searchsorted(t, tp + 0.06)))
        errs.append(e.force_n - F)
    assert np.max(np.abs(errs)) < 0.15
    assert abs(np.mean(errs)) < 0.02
    assert estimate_click(t, 2.0 * t) is None


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("cap", [0.0, -5.0, float("nan")])
def test_cap_not_positive_is_an_error_before_motion(cap):
    with pytest.raises(PressError, match="cap_n"):
        PressButton(cap_n=cap)
    with pytest.raises(PressError, match="cap_n"):
        PressParams(cap_n=cap).validate()


def test_cli_refuses_a_bad_cap(capsys):
    assert cli_main(["buttons", "--cap", "0", "--json"]) == 2
    out = capsys.readouterr()
    assert "cap_n must be > 0" in out.err and out.out == ""


# ---------------------------------------------------------------------- pressing
def test_buttons_ur5_nine_of_nine(ur5, tmp_path):
    """The issue's figure: |measured − true| ≤ 0.3 N on 9 of 9 buttons, peak press force
    ≤ 16 N (sensor and true contact), no limit violated; reports written."""
    run = run_buttons("ur5", teach=False, seed=0)
    fig = run.figures()
    assert fig["buttons_passed"] == N_BUTTONS
    assert fig["click_err_max_n"] <= TOLERANCE_N
    assert all(abs(e) <= TOLERANCE_N for e in fig["click_err_n"])
    assert fig["peak_force_n"] <= PEAK_LIMIT_N
    assert fig["limit_violations"] == 0 and fig["nan_commands"] == 0
    assert fig["status"] == "done"
    for r in run.reports:
        assert r.clicked and r.stop_reason == "cap"
        assert r.peak_contact_n >= 0.9 * 15.0          # pressed on to the cap
    js, cs = write_reports(run, tmp_path)
    doc = json.loads(js.read_text())
    assert len(doc["buttons"]) == N_BUTTONS
    assert doc["figures"]["click_err_n"] == pytest.approx(fig["click_err_n"])
    rows = list(csv.DictReader(cs.open()))
    assert [float(r["true_click_n"]) for r in rows] == pytest.approx(CLICKS)


def test_press_is_deterministic(ur5):
    def once():
        backend, panel, model = build_world(ur5, seed=3)
        T = design_poses(ur5, model, panel)[2]
        rt = Runtime(backend)
        rt.run(CartesianMove(T))
        press = PressButton(T)
        res = rt.run(press, max_time=30.0)
        return press.click_force_n, res.cycles, press.peak_force_n

    assert once() == once()


def test_missed_button_is_no_click_and_retracts(ur5):
    """Pressing the rigid plate between buttons: no click reported, the force stays under
    the peak limit, the tool is back at the approach pose."""
    backend, panel, model = build_world(ur5, seed=0)
    T = design_poses(ur5, model, panel)[4].copy()
    T[0, 3] += 0.02                                   # between two buttons
    rt = Runtime(backend)
    rt.run(CartesianMove(T))
    press = PressButton(T)
    peak = []
    res = rt.run(_Observed(press, lambda ctx: peak.append(
        backend.truth_contact_force("panel_plate"))), max_time=30.0)
    assert res.status == "done" and res.limit_violations == 0
    assert press.click is None and math.isnan(press.click_force_n)
    assert press.reason == "cap before a click"
    assert max(peak) <= PEAK_LIMIT_N
    assert np.linalg.norm(backend.truth_tcp_pose()[:3, 3] - T[:3, 3]) < 1e-3


def test_no_contact_stops_the_robot(ur5):
    """No button under the tool: the press gives up after max_travel, the runtime brakes
    to a stop (controlled stop, never left moving)."""
    backend, panel, _model = build_world(ur5, seed=0)
    panel.place([0.5, 0.5, -0.5])                      # panel out of the way
    rt = Runtime(backend)
    res = rt.run(PressButton(max_travel=0.015), max_time=30.0)
    assert res.status == "stopped" and "no cap force" in res.reason
    assert np.all(rt.dq_cmd == 0.0)
    for _ in range(round(0.3 / backend.period)):      # the servos settle on zero
        backend.send(rt.dq_cmd, rt.q_target)
        backend.sync()
    assert np.max(np.abs(backend.read_state().dq)) < 1e-3


# ---------------------------------------------------------------------- teaching
def test_teach_by_guiding_then_reproduce(ur5, tmp_path):
    """The operator teaches the 9 approach poses by guiding; the saved program loads and
    validates; pressing taught buttons meets the 0.3 N figure; a saved program reproduces."""
    path = tmp_path / "buttons_ur5.json"
    run = run_buttons("ur5", teach=True, buttons=[0, 8], seed=0, save_to=path)
    fig = run.figures()
    assert fig["taught"] and fig["save_timeouts"] == 0
    assert fig["teach_err_max_mm"] <= 1.5
    assert fig["buttons_passed"] == 2 and fig["peak_force_n"] <= PEAK_LIMIT_N
    assert fig["limit_violations"] == 0
    prog = load_program(path, robot=ur5)
    assert [w.kind for w in prog.waypoints] == ["approach"] * N_BUTTONS
    assert sorted(w.name for w in prog.waypoints) == [f"button_{i}" for i in range(9)]
    again = run_buttons("ur5", program=path, buttons=[4], seed=1)
    rep = again.reports[0]
    assert rep.passed and again.taught
    assert rep.approach_m == pytest.approx(prog.waypoint("button_4").position.tolist())
