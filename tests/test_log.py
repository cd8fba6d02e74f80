"""RunLog / read_log: MCAP round trip, file validity, atomic rename, NaN as null."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from qp_cobot.log import RunLog, read_log, read_meta

JOINTS = [f"joint_{i}" for i in range(6)]


def _cycles(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append({
            "q": rng.uniform(-3, 3, 6), "dq": rng.standard_normal(6),
            "wrench_raw": rng.standard_normal(6) * 10, "wrench_comp": rng.standard_normal(6),
            "command": rng.standard_normal(6) * 1e-7,
            "skill": "hand_guide" if i < n // 2 else "hold",
            "residuals": {"tcp_pose": float(rng.standard_normal()),
                          "posture": float(rng.standard_normal()) * 1e-9},
            "qp_status": "ok", "cost": float(rng.uniform(0, 1e6)), "active": bool(i % 2)})
    return out


def _write(path, cycles, period=0.002, meta=None) -> RunLog:
    with RunLog(path, "ur5", JOINTS, meta, period=period) as log:
        for i, c in enumerate(cycles):
            log.record(i * period, **c)
    return log


def test_round_trip(tmp_path):
    path = tmp_path / "run.mcap"
    cycles = _cycles(100)
    log = _write(path, cycles, meta={"seed": 3, "gains": np.array([1.0, 2.0])})
    assert log.path == path and log.completed and log.n_records == 100
    cols = read_log(path)
    assert set(cols) == {"t", "q", "dq", "wrench_raw", "wrench_comp", "command", "skill",
                         "residuals.tcp_pose", "residuals.posture", "qp_status", "cost",
                         "active"}
    np.testing.assert_allclose(cols["t"], np.arange(100) * 0.002, rtol=0, atol=1e-12)
    for name in ("q", "dq", "wrench_raw", "wrench_comp", "command"):
        expected = np.array([c[name] for c in cycles])
        assert cols[name].shape == (100, 6)
        np.testing.assert_allclose(cols[name], expected, rtol=1e-12, atol=1e-12)
        assert np.array_equal(cols[name], expected)     # 17 digits: bit-exact in fact
    for key in ("tcp_pose", "posture"):
        np.testing.assert_allclose(cols[f"residuals.{key}"],
                                   [c["residuals"][key] for c in cycles], rtol=1e-12, atol=0)
    np.testing.assert_allclose(cols["cost"], [c["cost"] for c in cycles], rtol=1e-12)
    assert cols["active"].dtype == bool and list(cols["active"]) == [c["active"] for c in cycles]
    assert cols["skill"] == [c["skill"] for c in cycles]
    assert cols["qp_status"] == ["ok"] * 100
    meta = read_meta(path)
    assert meta["robot"] == "ur5" and meta["joints"] == JOINTS and meta["period"] == 0.002
    assert meta["seed"] == 3 and meta["gains"] == [1.0, 2.0]


def test_valid_mcap_with_json_schema(tmp_path):
    path = tmp_path / "run.mcap"
    _write(path, _cycles(10))
    seen = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 11
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            json.loads(schema.data)                             # the schema is JSON
            seen.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    assert len(seen["/meta"]) == 1 and len(seen["/cycle"]) == 10
    assert seen["/meta"][0][1]["robot"] == "ur5"
    times = [ns for ns, _ in seen["/cycle"]]
    assert times == [round(i * 0.002 * 1e9) for i in range(10)]
    assert seen["/meta"][0][0] == times[0]                     # /meta at the start
    assert set(seen["/cycle"][0][1]) >= {"t", "q", "skill", "residuals"}


def _check_foxglove_schema(schema: dict, where: str = "") -> None:
    """The rules of Foxglove's JSON-schema parser (mcap-support parseJsonSchema): objects
    need "type": "object" and "properties"; each field one "type" string; array items
    scalars or objects (no arrays of arrays)."""
    assert schema.get("type") == "object", where
    assert isinstance(schema.get("properties"), dict), where
    for name, field in schema["properties"].items():
        kind = field.get("type")
        assert kind in ("boolean", "string", "number", "integer", "object", "array"), (
            f"{where}.{name}: {kind!r}")
        if kind == "object":
            _check_foxglove_schema(field, f"{where}.{name}")
        if kind == "array":
            item = field["items"].get("type")
            assert item in ("boolean", "string", "number", "integer", "object"), (
                f"{where}.{name}[]: {item!r}")


def test_schemas_foxglove_compatible(tmp_path):
    path = tmp_path / "run.mcap"
    with RunLog(path, "ur5", JOINTS, {"note": "x"}, period=0.008) as log:
        for i, c in enumerate(_cycles(3)):
            log.record(i * 0.008, T_world_tcp=np.eye(4), **c)
    with open(path, "rb") as f:
        schemas = {c.topic: json.loads(s.data) for s, c, _ in make_reader(f).iter_messages()}
    assert set(schemas) == {"/meta", "/cycle"}
    for topic, schema in schemas.items():
        _check_foxglove_schema(schema, topic)
    assert schemas["/cycle"]["properties"]["T_world_tcp"]["x-shape"] == [4, 4]
    cols = read_log(path)
    assert cols["T_world_tcp"].shape == (3, 4, 4)
    np.testing.assert_array_equal(cols["T_world_tcp"][2], np.eye(4))


def test_part_file_renamed_on_close(tmp_path):
    path = tmp_path / "sub" / "run.mcap"
    log = RunLog(path, "ur5", JOINTS)
    part = tmp_path / "sub" / "run.mcap.part"
    assert log.part_path == part
    log.record(0.0, q=np.zeros(6))
    assert part.exists() and not path.exists()
    log.close()
    assert path.exists() and not part.exists()
    log.close()                                             # idempotent
    with pytest.raises(ValueError, match="closed"):
        log.record(1.0, q=np.zeros(6))


def test_exception_keeps_part_file(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError), RunLog(path, "ur5", JOINTS) as log:
        for i in range(5):
            log.record(i * 0.01, q=np.full(6, float(i)))
        raise RuntimeError("controller fault")
    assert not path.exists()
    part = tmp_path / "run.mcap.part"
    assert part.exists()
    assert read_log(part)["q"].shape == (5, 6)              # complete MCAP for post-mortem


def test_hard_crash_leaves_readable_part(tmp_path):
    path = tmp_path / "run.mcap"
    code = (
        "import os, numpy as np\n"
        "from qp_cobot.log import RunLog\n"
        f"log = RunLog({str(path)!r}, 'ur5', ['a'] * 6, chunk_size=16 * 1024)\n"
        "for i in range(2000):\n"
        "    log.record(i * 0.002, q=np.full(6, float(i)), skill='hold')\n"
        "os._exit(3)\n")
    rc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, check=False).returncode
    assert rc == 3
    assert not path.exists()
    with pytest.warns(UserWarning, match="truncated"):
        cols = read_log(str(path) + ".part")
    n = len(cols["t"])
    assert 0 < n < 2000
    np.testing.assert_array_equal(cols["q"][:, 0], np.arange(n))


def test_nan_written_as_null_read_as_nan(tmp_path):
    path = tmp_path / "run.mcap"
    with RunLog(path, "ur5", JOINTS, compression="none") as log:
        log.record(0.0, q=np.array([0.0, np.nan, 1.0, np.inf, -np.inf, 2.0]), cost=np.nan,
                   residuals={"a": np.nan, "b": 1.0}, m=np.eye(2) * np.nan, skill="NaN")
        log.record(0.001, q=np.arange(6.0), cost=1.0, residuals={"b": 2.0}, m=np.eye(2),
                   skill="ok")
    with open(path, "rb") as f:
        raw = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages()
               if c.topic == "/cycle"]                      # strict JSON: no NaN tokens
    assert raw[0]["q"] == [0, None, 1, None, None, 2]
    assert raw[0]["cost"] is None and raw[0]["residuals"] == {"a": None, "b": 1}
    assert raw[0]["skill"] == "NaN"
    with open(path, "rb") as f:                             # uncompressed: raw JSON text
        data = f.read()
    assert b'"q":[0,null,1,null,null,2]' in data
    assert b"NaN" not in data.replace(b'"NaN"', b"") and b"Infinity" not in data
    cols = read_log(path)
    np.testing.assert_array_equal(np.isnan(cols["q"][0]), [0, 1, 0, 1, 1, 0])
    np.testing.assert_array_equal(cols["q"][1], np.arange(6.0))
    assert np.isnan(cols["cost"][0]) and cols["cost"][1] == 1.0
    assert np.isnan(cols["residuals.a"]).all()              # NaN, then absent
    np.testing.assert_array_equal(cols["residuals.b"], [1.0, 2.0])
    assert cols["m"].shape == (2, 2, 2) and np.isnan(cols["m"][0]).all()


def test_bad_records_rejected(tmp_path):
    with RunLog(tmp_path / "run.mcap", "ur5", JOINTS) as log:
        log.record(0.0, q=np.zeros(6), skill="a")
        with pytest.raises(ValueError, match="missing.*skill"):
            log.record(0.1, q=np.zeros(6))
        with pytest.raises(ValueError, match="unexpected.*extra"):
            log.record(0.1, q=np.zeros(6), skill="a", extra=1.0)
        with pytest.raises(TypeError, match="'skill'"):
            log.record(0.1, q=np.zeros(6), skill=3)
        with pytest.raises(ValueError, match="negative"):
            log.record(-1.0, q=np.zeros(6), skill="a")
        with pytest.raises(ValueError, match="bad time"):
            log.record(float("nan"), q=np.zeros(6), skill="a")
        log.record(0.2, q=np.ones(6), skill="b")
    cols = read_log(tmp_path / "run.mcap")
    assert cols["skill"] == ["a", "b"]
    with pytest.raises(ValueError, match="redefine"):
        RunLog(tmp_path / "x.mcap", "ur5", JOINTS, meta={"robot": "other"})


def test_record_is_cheap(tmp_path):
    """Per-call cost of a 6-joint record; the bound is loose (shared CI machines)."""
    cycles = _cycles(2000, seed=1)
    costs = np.empty(len(cycles))
    with RunLog(tmp_path / "run.mcap", "ur5", JOINTS) as log:
        for i, c in enumerate(cycles):
            t0 = time.perf_counter()
            log.record(i * 0.002, **c)
            costs[i] = time.perf_counter() - t0
    assert np.median(costs) < 100e-6, f"median {np.median(costs) * 1e6:.1f} µs"
    assert os.path.getsize(tmp_path / "run.mcap") > 0


def test_summary_topic_round_trip(tmp_path):
    """write_summary: one /summary message per call (before or after the cycles), /meta
    written once, Foxglove-compatible schema, NaN → null."""
    from qp_cobot.log import read_summaries

    path = tmp_path / "run.mcap"
    with RunLog(path, "ur5", JOINTS, period=0.008) as log:
        log.write_summary(0.0, {"status": "early", "x": float("nan")})
        for i, c in enumerate(_cycles(4)):
            log.record(i * 0.008, **c)
        log.write_summary(0.024, {"status": "done", "cycles": 4,
                                  "timing": {"jitter_histogram": {"edges_us": [-1.0, 1.0],
                                                                  "counts": [0, 3, 0]}}})
    with open(path, "rb") as f:
        msgs = [(c.topic, json.loads(s.data)) for s, c, _ in make_reader(f).iter_messages()]
    assert [t for t, _ in msgs].count("/meta") == 1
    for topic, schema in {t: s for t, s in msgs}.items():
        _check_foxglove_schema(schema, topic)
    sums = read_summaries(path)
    assert [s["status"] for s in sums] == ["early", "done"]
    assert sums[0]["x"] is None
    assert sums[1]["timing"]["jitter_histogram"]["counts"] == [0, 3, 0]
    assert len(read_log(path)["t"]) == 4


def test_runtime_writes_the_jitter_histogram(tmp_path):
    """A run's /summary carries the loop's deadline figures (period jitter histogram in µs,
    overruns), the same as RunResult.timing; the histogram counts every period."""
    from qp_cobot.config import load_robot_config
    from qp_cobot.log import read_summaries
    from qp_cobot.realtime import JITTER_EDGES_US
    from qp_cobot.runtime import Runtime
    from qp_cobot.sim import SimBackend
    from qp_cobot.skills.motion import JointMove

    cfg = load_robot_config("ur5")
    path = tmp_path / "move.mcap"
    rt = Runtime(SimBackend(cfg), log_path=path)
    res = rt.run(JointMove(cfg.home + 0.05), max_time=5.0)
    assert res.status == "done"
    (s,) = read_summaries(path)
    assert s["status"] == "done" and s["cycles"] == res.cycles and s["overruns"] == 0
    tm = s["timing"]
    h = tm["jitter_histogram"]
    assert h["edges_us"] == list(JITTER_EDGES_US) and len(h["counts"]) == len(h["edges_us"]) + 1
    assert sum(h["counts"]) == res.cycles - 1 == len(res.period_us)
    assert tm == json.loads(json.dumps(res.timing))
    assert tm["period_s"] == cfg.period and tm["realtime"] is False
    # lock-step: as fast as the CPU allows, so the measured periods are the loop's own work
    assert tm["period_us_max"] == pytest.approx(res.period_us.max())
    assert tm["period_us_p50"] > 0 and tm["work_us_p50"] > 0
