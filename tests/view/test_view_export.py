"""``swarm-ctl export RUN_DIR --mcap``: read back with the ``mcap`` reader, compared with the
run's trajectory.csv value for value."""

from __future__ import annotations

import json
import math
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader

from swarm_ctl.cli import main, simulate_main
from swarm_ctl.export import SCHEMAS, export_mcap
from swarm_ctl.report import TRAJECTORY_COLUMNS, read_trajectory_csv

pytestmark = pytest.mark.timeout(60)
COL = {c: i for i, c in enumerate(TRAJECTORY_COLUMNS)}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    simulate_main(None, out, duration_s=1.0, figures=False, progress=False)
    return out


def _read(path):
    by_topic = defaultdict(list)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            by_topic[channel.topic].append((schema.name, msg.log_time, json.loads(msg.data)))
    return summary, by_topic


def test_mcap_export_reads_back_equal_to_the_trajectory(run, capsys):
    assert main(["export", str(run), "--mcap"]) == 0
    path = run / "run.mcap"
    assert f"wrote {path}" in capsys.readouterr().out
    summary, topics = _read(path)
    tab = read_trajectory_csv(run / "trajectory.csv")
    steps = 200
    want = {f"/agent{a}/{k}" for a in range(4) for k in ("pose", "command", "disturbance")}
    want |= {f"/agent{a}/{k}" for a in range(1, 4) for k in ("error", "estimate")}
    assert set(topics) == want | {"/swarm/poses"}
    assert all(len(v) == steps for v in topics.values())
    schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert schemas["foxglove.PoseInFrame"]["properties"]["pose"]["properties"].keys() == {
        "position",
        "orientation",
    }
    for a in range(4):
        rows = tab[tab[:, COL["agent"]] == a]
        poses = topics[f"/agent{a}/pose"]
        assert [p[0] for p in poses] == ["foxglove.PoseInFrame"] * steps
        assert [p[1] for p in poses] == [round(t * 1e9) for t in rows[:, COL["t_s"]]]
        x = [p[2]["pose"]["position"]["x"] for p in poses]
        y = [p[2]["pose"]["position"]["y"] for p in poses]
        assert x == rows[:, COL["x"]].tolist() and y == rows[:, COL["y"]].tolist()
        q = [p[2]["pose"]["orientation"] for p in poses]
        theta = [2 * math.atan2(o["z"], o["w"]) for o in q]
        assert np.allclose(theta, rows[:, COL["theta"]], atol=1e-12)
        cmd = topics[f"/agent{a}/command"]
        assert [c[2]["v"] for c in cmd] == rows[:, COL["v"]].tolist()
        assert [c[2]["w"] for c in cmd] == rows[:, COL["w"]].tolist()
        dist = topics[f"/agent{a}/disturbance"]
        assert [d[2]["d1"] for d in dist] == rows[:, COL["d1"]].tolist()
        if a == 0:
            continue
        err = topics[f"/agent{a}/error"]
        for k in ("e_x", "e_y", "e_theta"):
            assert [e[2][k] for e in err] == rows[:, COL[k]].tolist()
        est = topics[f"/agent{a}/estimate"]
        for k in ("x_hat", "theta_hat", "d1_hat", "d2_hat", "J_hat", "wc_norm", "wa_norm"):
            assert [e[2][k] for e in est] == rows[:, COL[k]].tolist()
        assert max(abs(e[2]["d1_hat"]) for e in est) > 0.1  # premise: the estimates are live
    swarm = topics["/swarm/poses"]
    assert all(len(m[2]["poses"]) == 4 for m in swarm)


def test_mcap_messages_conform_to_their_schemas(run, tmp_path):
    """Every schema is valid JSON Schema and every message (every 10th step) validates."""
    jsonschema = pytest.importorskip("jsonschema")
    path = export_mcap(run, tmp_path / "x.mcap", every=10)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        validators = {}
        n = 0
        for schema, _channel, msg in reader.iter_messages():
            if schema.id not in validators:
                doc = json.loads(schema.data)
                jsonschema.Draft7Validator.check_schema(doc)
                validators[schema.id] = jsonschema.Draft7Validator(doc)
            errors = list(validators[schema.id].iter_errors(json.loads(msg.data)))
            assert not errors, (schema.name, errors[0].message)
            n += 1
    assert n == 19 * 20 and len(validators) == 6
    # the check can fail: a broken pose does not pass
    bad = {"timestamp": {"sec": -1, "nsec": 0}, "frame_id": 3, "pose": {}}
    pose = jsonschema.Draft7Validator(SCHEMAS["foxglove.PoseInFrame"])
    assert len(list(pose.iter_errors(bad))) == 2  # sec < 0, frame_id not a string


def test_mcap_export_decimates_and_refuses_a_non_run(run, tmp_path, capsys):
    out = tmp_path / "every10.mcap"
    assert main(["export", str(run), "--mcap", "--out", str(out), "--every", "10"]) == 0
    _, topics = _read(out)
    assert len(topics["/agent1/estimate"]) == 20
    assert [m[2]["step"] for m in topics["/agent1/estimate"]][:3] == [0, 10, 20]
    capsys.readouterr()
    assert main(["export", str(tmp_path), "--mcap"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a finished run (no trajectory.csv)" in err
    assert main(["export", str(run), "--mcap", "--every", "0"]) == 2
    assert "--every = 0: must be >= 1" in capsys.readouterr().err
