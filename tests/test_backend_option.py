"""``--backend``: the guiding scenario through the b-CAP socket (in-process bcap-sim,
VS-087 position streaming) gives the figures of the in-process simulation."""

import json
import math

import pytest

from qp_cobot.cli import main
from qp_cobot.scenarios.guiding import run_guiding


@pytest.fixture(scope="module")
def runs():
    return {be: run_guiding("vs087", "circle", backend=be) for be in ("sim", "bcap-sim")}


def test_guide_circle_through_bcap_sim(runs):
    f, ref = runs["bcap-sim"].figures, runs["sim"].figures
    res = runs["bcap-sim"].result
    assert res.status == "done", res.reason
    assert f["limit_violations"] == 0 and f["nan_commands"] == 0
    assert set(f) == set(ref)
    for k, v in f.items():
        if isinstance(v, float):
            assert math.isfinite(v), k
    b = res.metrics["bcap"]
    assert b["moves"] == res.cycles and b["server_fallbacks"] == 0 and b["recoveries"] == 0
    # the same physics through the socket; the operator acts one cycle later (on_step)
    assert abs(f["speed_gain_err_pct"] - ref["speed_gain_err_pct"]) < 0.2
    assert f["speed_gain_err_pct"] < 5.0
    assert abs(f["release_stop_s"] - ref["release_stop_s"]) <= 0.01
    assert f["max_tcp_speed_mm_s"] == pytest.approx(ref["max_tcp_speed_mm_s"], abs=2.0)
    assert f["max_joint_speed_ratio"] <= 1.0


def test_bcap_sim_refuses_velocity_robots():
    with pytest.raises(ValueError, match="position"):
        run_guiding("ur5", "circle", backend="bcap-sim")


def test_cli_real_backends_need_a_host(capsys):
    assert main(["guide", "--robot", "vs087", "--backend", "bcap"]) == 2
    assert "--host" in capsys.readouterr().err
    assert main(["guide", "--robot", "ur5", "--backend", "bcap-sim", "--json"]) == 2


def test_cli_bcap_to_nobody_listening_fails_cleanly(capsys):
    import socket
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    assert main(["guide", "--robot", "vs087", "--backend", "bcap", "--host", "127.0.0.1",
                 "--port", str(port)]) == 2
    assert "cannot connect" in capsys.readouterr().err


def test_cli_faults_json_last_line(capsys):
    assert main(["faults", "--robot", "ur5", "--only", "sensor_nan,malformed_config",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["all_passed"] and [f["name"] for f in out["faults"]] == ["sensor_nan",
                                                                         "malformed_config"]


def test_buttons_through_bcap_sim():
    """One button of the panel pressed on the VS-087 through the b-CAP socket: the same
    click force as in-process (same physics, lock-step)."""
    from qp_cobot.scenarios.buttons import run_buttons
    fig = {be: run_buttons("vs087", teach=False, buttons=[4], backend=be).figures()
           for be in ("sim", "bcap-sim")}
    b, s = fig["bcap-sim"], fig["sim"]
    assert b["buttons_passed"] == 1 and b["limit_violations"] == 0 and b["status"] == "done"
    assert b["click_err_max_n"] == pytest.approx(s["click_err_max_n"], abs=0.01)
    assert b["peak_force_n"] <= 16.0
