"""The run's MCAP log and live stream read by the TypeScript libraries Foxglove itself uses
(``@mcap/core`` + ``@mcap/nodejs`` + ``@mcap/support``; ``@foxglove/ws-protocol``), run by node
from tests/node/ (versions pinned in its package.json and package-lock.json). Our own Python
readers could share a misreading of the format with our writers; these cannot."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from rt_helpers import RuntimeConfig, run

pytest.importorskip("mcap", reason="mcap not installed (pip install exotraj: mcap==1.6.0)")

from exotraj.runtime.fakes import ExtrapolatingPredictor, synthetic_gait_trial  # noqa: E402
from exotraj.runtime.telemetry.log import parquet_to_mcap, read_log  # noqa: E402
from exotraj.runtime.telemetry.mcap_log import TickTopics  # noqa: E402

NODE_DIR = Path(__file__).resolve().parents[1] / "node"
LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"
PER_TICK = ["/exo/sensors", "/exo/state", "/exo/reference", "/exo/torque", "/exo/timing", "/exo/solver",
            "/exo/safety"]
ALL_TOPICS = PER_TICK + ["/exo/prediction", "/exo/events"]


def _installed_ok() -> bool:
    """Every pinned package present at its pinned version (a stale node_modules is reinstalled)."""
    deps = json.loads((NODE_DIR / "package.json").read_text())["dependencies"]
    for name, version in deps.items():
        pj = NODE_DIR / "node_modules" / name / "package.json"
        if not pj.exists() or json.loads(pj.read_text()).get("version") != version:
            return False
    return True


@pytest.fixture(scope="module")
def node():
    """The node executable with tests/node's packages installed (``npm ci`` once if missing)."""
    exe = shutil.which("node")
    if exe is None:
        pytest.skip("node not found on PATH (the viewer-library checks need Node.js >= 18)")
    major = int(subprocess.run([exe, "--version"], capture_output=True, text=True).stdout.strip().lstrip("v")
                .split(".")[0])
    if major < 18:
        pytest.skip(f"node {major} is too old for the viewer-library checks (need >= 18)")
    if not _installed_ok():
        npm = shutil.which("npm")
        if npm is None:
            pytest.skip("npm not found: cannot install tests/node's packages (npm ci --prefix tests/node)")
        # --ignore-scripts: no package here needs an install script (protobufjs's only prints)
        r = subprocess.run([npm, "ci", "--prefix", str(NODE_DIR), "--ignore-scripts", "--no-audit", "--no-fund"],
                           capture_output=True, text=True, timeout=600)
        if r.returncode != 0 or not _installed_ok():
            pytest.skip(f"npm ci --prefix tests/node failed (offline?): {(r.stderr or r.stdout).strip()[-400:]}")
    return exe


SAMPLE = 600  # the message index the checks print whole (the reference starts at tick 250)


def _check_mcap(node, path) -> dict:
    r = subprocess.run([node, str(NODE_DIR / "check_mcap.mjs"), str(path), str(SAMPLE)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _assert_read_by_foxglove_libs(rep, n_rows, n_predictions=None):
    """Every channel has its schema record with the declared encodings; both readers of
    @mcap/core see one message per tick on every per-tick topic; every message decodes and
    has only fields its schema declares."""
    by_topic = {c["topic"]: c for c in rep["channels"]}
    assert sorted(by_topic) == sorted(ALL_TOPICS)
    assert rep["streamComplete"], "the stream reader did not reach a valid footer"
    for topic, c in by_topic.items():
        assert c["hasSchema"] and c["schemaId"] in rep["streamSchemaIds"], topic
        assert (c["messageEncoding"], c["schemaEncoding"]) == ("json", "jsonschema"), topic
        assert c["schemaName"] == topic.strip("/").replace("/", "."), topic
        assert c["undecodable"] == 0 and c["fieldsNotInSchema"] == [], (topic, c["fieldsNotInSchema"])
        assert c["count"] == c["statisticsCount"] == c["streamCount"], topic
    for topic in PER_TICK:
        assert by_topic[topic]["count"] == n_rows, topic
    if n_predictions is not None:
        assert by_topic["/exo/prediction"]["count"] == n_predictions
    assert "exotraj_columns" in rep["metadata"]
    return by_topic


def test_mcap_log_read_by_foxglove_mcap_libraries(node, gait_trial, tmp_path):
    """A run's MCAP log (the writer process) and the Parquet log of the same replay, converted."""
    mc, pq = tmp_path / "run.mcap", tmp_path / "run.parquet"
    s, lp, _ = run([gait_trial], log=mc)
    s_pq, _, _ = run([gait_trial], log=pq)  # the replay is deterministic: the same ticks
    table = read_log(pq)
    assert s["ticks"] == s_pq["ticks"] == len(table)
    rep = _assert_read_by_foxglove_libs(_check_mcap(node, mc), len(table), s["predictions"])
    # the decoded message SAMPLE of a topic is the loop's row of that tick
    row = lp.recorder.table()[SAMPLE]
    col = lp.recorder.col
    torque = rep["/exo/torque"]["sample"]
    assert torque["tick"] == SAMPLE
    for c in ("torque_cmd_l", "torque_l", "torque_r"):
        assert np.isfinite(row[col[c]]) and torque[c] == row[col[c]], c
    assert rep["/exo/safety"]["sample"]["safety_state_name"] in ("ok", "hold", "fading", "fault")

    conv = tmp_path / "conv.mcap"
    parquet_to_mcap(pq, conv)
    rep = _assert_read_by_foxglove_libs(_check_mcap(node, conv), len(table))
    ref = rep["/exo/reference"]["sample"]
    assert ref["tick"] == SAMPLE
    for c in ("ref_angle_l", "ref_vel_r"):
        assert np.isfinite(table[c].iloc[SAMPLE]) and ref[c] == table[c].iloc[SAMPLE], c


def test_layout_parses_and_names_only_run_topics(gait_trial, tmp_path):
    """docs/foxglove-layout.json: a Foxglove layout whose every topic path names a topic and a
    field the run publishes (a renamed column would leave a panel silently empty)."""
    layout = json.loads(LAYOUT.read_text())
    assert {"configById", "globalVariables", "userNodes", "layout"} <= set(layout)
    panels = set(layout["configById"])

    def leaves(node):  # every panel id in the mosaic tree
        if isinstance(node, str):
            return {node}
        return leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == panels
    s, lp, _ = run([gait_trial], log=tmp_path / "run.mcap")
    tt = TickTopics(lp.columns)
    fields = {t: set(tt.schema(t)["properties"]) for t in tt.topics}
    from exotraj.runtime.telemetry.mcap_log import EVENT_SCHEMA, PREDICTION_SCHEMA

    fields["/exo/prediction"] = set(PREDICTION_SCHEMA["properties"])
    fields["/exo/events"] = set(EVENT_SCHEMA["properties"])
    paths = []
    for pid, cfg in layout["configById"].items():
        for p in cfg.get("paths", []) + ([cfg["xAxisPath"]] if cfg.get("xAxisPath") else []):
            paths.append(p["value"])
        if cfg.get("topicPath"):
            paths.append(cfg["topicPath"])
    assert len(paths) >= 10
    for path in paths:
        topic, _, rest = path.partition(".")
        assert topic in fields, path
        if rest:  # a field, maybe with a filter ({...}) or a slice ([:])
            name = rest.split("{")[0].split("[")[0]
            assert name in fields[topic], path
    used = {p.partition(".")[0] for p in paths}
    assert {"/exo/torque", "/exo/reference", "/exo/state", "/exo/solver", "/exo/safety", "/exo/prediction"} <= used


# --- the live stream ---------------------------------------------------------------------------


def _live_run(node, mode, tmp_path, seconds=2.5):
    """A real-time replay with the live view and a Parquet log; the node client connected
    (mode: its offered subprotocols) before the loop starts. (report, loop, log table)."""
    pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'exotraj[live]')")
    from exotraj.runtime.devices.replay import ReplayDevice
    from exotraj.runtime.loop import RuntimeLoop
    from exotraj.runtime.telemetry.live import LiveView
    from exotraj.timing import Timing
    from rt_helpers import BigPD

    timing = Timing()
    pq = tmp_path / "live.parquet"
    cfg = RuntimeConfig(timing=timing, log_path=str(pq), realtime=True, pin_cpus=False, duration_s=seconds)
    lp = RuntimeLoop(ExtrapolatingPredictor(timing, latency_s=0.004), BigPD(timing),
                     ReplayDevice([synthetic_gait_trial(duration_s=seconds + 1.0)]), cfg)
    view = LiveView(lp, port=0, rate_hz=20.0).start()
    p = subprocess.Popen([node, str(NODE_DIR / "check_live.mjs"), view.url, mode, "30"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = p.stdout.readline()  # "subscribed", or the report of a refused connection
        if first.strip() == "subscribed":
            time.sleep(0.3)  # the server applies the subscriptions
            lp.run()
            # communicate() closes the client's stdin: it prints its report and exits
            out, err = p.communicate(timeout=30)
        else:
            out, err = first + p.communicate(timeout=30)[0], ""
    finally:
        if p.poll() is None:
            p.kill()
        stats = view.stop()
    assert stats["error"] is None
    rep = json.loads(out.strip().splitlines()[-1])
    rep["returncode"] = p.returncode
    table = read_log(pq) if pq.exists() else None
    return rep, lp, table


def test_live_stream_read_by_foxglove_ws_protocol_client(node, tmp_path):
    """@foxglove/ws-protocol offering foxglove.sdk.v1 (as a current Foxglove app does, alone or
    before foxglove.websocket.v1): all channels, and the torque it receives is what the loop
    logged at those ticks."""
    rep, lp, table = _live_run(node, "both", tmp_path)
    assert rep["connected"] and rep["subprotocol"] == "foxglove.sdk.v1", rep["errors"]
    assert [e for e in rep["errors"] if not e.startswith("timed out")] == []
    chans = {c["topic"]: c for c in rep["channels"]}
    assert sorted(chans) == sorted(ALL_TOPICS)
    for topic, c in chans.items():
        assert (c["encoding"], c["schemaEncoding"]) == ("json", "jsonschema"), topic
        assert c["schemaName"] == topic.strip("/").replace("/", "."), topic
        assert set(json.loads(c["schema"])["properties"]), topic
    # decimated to 20 Hz: a 2.5 s run gives tens of rows per topic, not hundreds
    n = rep["counts"]["/exo/torque"]
    assert 10 <= n <= 0.1 * len(table) + 5, (n, len(table))
    for topic in PER_TICK:
        assert rep["counts"][topic] == n, topic  # every topic of a row goes out together
    assert rep["counts"]["/exo/prediction"] >= 5
    ticks = [m["value"]["tick"] for m in rep["messages"]["/exo/torque"]]
    assert ticks == sorted(set(ticks))
    by_tick = table.set_index("tick")

    def same(got, want):  # a value the tick lacks is NaN in the log and null on the wire
        return (got is None and np.isnan(want)) or got == want

    finite = 0
    for m in rep["messages"]["/exo/torque"]:
        v = m["value"]
        for c in ("torque_cmd_l", "torque_cmd_r", "torque_l", "torque_r"):
            assert same(v[c], by_tick.at[v["tick"], c]), (v["tick"], c, v[c])
        finite += v["torque_cmd_l"] is not None
    assert finite >= 5  # the comparison covered assisted ticks, not only the warm-up
    for m in rep["messages"]["/exo/state"]:
        v = m["value"]
        assert same(v["state_angle_l"], by_tick.at[v["tick"], "state_angle_l"]), v["tick"]
    bases = {int(b): p for b, _s, p in lp.predictions}
    for m in rep["messages"]["/exo/prediction"]:
        v = m["value"]
        np.testing.assert_array_equal(v["angle_r"], bases[v["base_tick"]][:, 1])
        assert len(v["velocity_l"]) == lp.timing.pred_steps


def test_live_stream_refuses_foxglove_websocket_v1_only_clients(node, tmp_path):
    """foxglove-sdk 0.30.3 accepts only foxglove.sdk.v1 (its handshake has no other name):
    ws-protocol's default offer, foxglove.websocket.v1 alone (what older viewers offer), is refused
    at the handshake with HTTP 400. README "Viewing a run" says which viewers connect."""
    rep, _, _ = _live_run(node, "v1", tmp_path)
    assert rep["offered"] == ["foxglove.websocket.v1"]
    assert not rep["connected"] and rep["returncode"] == 3
    assert any("400" in e for e in rep["errors"]), rep["errors"]
