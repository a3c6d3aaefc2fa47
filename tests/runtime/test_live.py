"""Live view: a Foxglove WebSocket client subscribes and receives the run's topics."""

from __future__ import annotations

import asyncio
import json
import struct

import numpy as np
import pytest
from rt_helpers import run

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'exotraj[live]')")
websockets = pytest.importorskip("websockets", reason="websockets not installed (a test dependency of the live view)")

from exotraj.runtime.telemetry.live import SUBPROTOCOL, LiveView  # noqa: E402


async def _client(url, trigger, want_topics, timeout=10.0):
    """Connect, subscribe to every advertised channel, call ``trigger``, collect one message per topic."""
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:
        channels = {}
        while not set(want_topics) <= {c["topic"] for c in channels.values()}:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if msg.get("op") == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        subs = [{"id": i, "channelId": cid} for i, cid in enumerate(channels)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        topic_of_sub = {s["id"]: channels[s["channelId"]]["topic"] for s in subs}
        await asyncio.sleep(0.3)  # the server applies the subscription
        trigger()
        got: dict[str, dict] = {}
        while not set(want_topics) <= set(got):
            raw = await asyncio.wait_for(ws.recv(), timeout)
            if isinstance(raw, bytes) and raw[0] == 0x01:  # message data
                sub_id, _t = struct.unpack_from("<IQ", raw, 1)
                got[topic_of_sub[sub_id]] = json.loads(raw[13:])
        return channels, got


def test_live_stream_delivers_the_topics(gait_trial):
    s, lp, _ = run([gait_trial])
    view = LiveView(lp, port=0, rate_hz=20.0).start()
    try:
        assert view.port > 0

        def trigger():
            view._last_tick = -1  # the run is over: publish its last row again
            view._n_pred = 0

        topics = ["/exo/sensors", "/exo/torque", "/exo/safety", "/exo/prediction", "/exo/solver"]
        channels, got = asyncio.run(_client(view.url, trigger, topics))
        assert {c["encoding"] for c in channels.values()} == {"json"}
        last = lp.recorder.table()[-1]
        col = lp.recorder.col
        assert got["/exo/sensors"]["tick"] == s["ticks"] - 1
        assert got["/exo/torque"]["torque_l"] == pytest.approx(last[col["torque_l"]])
        assert got["/exo/safety"]["safety_state_name"] in ("ok", "hold", "fading", "fault")
        np.testing.assert_allclose(got["/exo/prediction"]["angle_l"], lp.predictions[-1][2][:, 0])
    finally:
        stats = view.stop()
    assert stats["error"] is None and stats["messages_published"] >= len(topics)


def test_live_is_decimated(gait_trial):
    """The publisher sends at most one row per period, whatever the tick rate."""
    s, lp, _ = run([gait_trial])
    view = LiveView(lp, port=0, rate_hz=50.0)
    view.start()
    try:
        n1 = view.publish_once()
        n2 = view.publish_once()  # no new tick since: nothing per tick again
    finally:
        view.stop()
    assert n1 >= len(view.topics.topics) and n2 == 0


def test_live_accepts_only_the_sdk_subprotocol(gait_trial):
    """foxglove-sdk 0.30.3 refuses a client offering only foxglove.websocket.v1 (older viewers)
    at the handshake; offering both, as current viewers do, it picks foxglove.sdk.v1."""
    s, lp, _ = run([gait_trial])
    view = LiveView(lp, port=0).start()

    async def offer(protocols):
        try:
            async with websockets.connect(view.url, subprotocols=protocols) as ws:
                return ws.subprotocol
        except websockets.exceptions.InvalidStatus as e:
            return e.response.status_code

    try:
        assert asyncio.run(offer(["foxglove.websocket.v1"])) == 400
        assert asyncio.run(offer(["foxglove.sdk.v1", "foxglove.websocket.v1"])) == SUBPROTOCOL
    finally:
        view.stop()
