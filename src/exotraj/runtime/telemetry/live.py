"""Live view of a running loop (``exotraj run --live``): the MCAP log's topics streamed over a
Foxglove WebSocket (``foxglove-sdk``), which Foxglove and Lichtblick open as a live connection.

Decimated so the tick is unaffected: a thread of its own wakes ``rate_hz`` times a second, takes
the latest row the tick thread has committed to the run's table (it never touches the tick's
state otherwise), and publishes it on each per-tick topic (:class:`~.mcap_log.TickTopics`), plus
the newest prediction and new safety events. JSON messages with the same JSON schemas (and
schema names) as the MCAP file, so a layout made on a log works live too.

foxglove-sdk 0.30.3's server accepts only the WebSocket subprotocol ``foxglove.sdk.v1`` (and its
``foxglove.sdk.v1.1``); a client offering only the older name ``foxglove.websocket.v1`` (the same
protocol, renamed) is refused at the handshake with HTTP 400. README "Viewing a run" lists which
viewers connect.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from exotraj.errors import ExotrajError
from exotraj.validation import check_positive
from exotraj.runtime.telemetry.mcap_log import EVENT_SCHEMA, PREDICTION_SCHEMA, TickTopics, prediction_message

SUBPROTOCOL = "foxglove.sdk.v1"  # the only one the server accepts (see the module doc)


def require_foxglove():
    try:
        import foxglove
    except ModuleNotFoundError:
        raise ExotrajError("the live view needs foxglove-sdk: pip install 'exotraj[live]'") from None
    return foxglove


class LiveView:
    def __init__(self, loop, host: str = "127.0.0.1", port: int = 8765, rate_hz: float = 20.0) -> None:
        check_positive(rate_hz, "--live-rate", error=ExotrajError)
        self.fg = require_foxglove()
        self.loop = loop
        self.host, self.port = host, int(port)
        self.period = 1.0 / float(rate_hz)
        self.topics = TickTopics(loop.columns)
        self._tick_col = self.topics.columns.index("tick")
        self._ctx = None
        self._server = None
        self._channels: dict = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.published = 0
        self._last_tick = -1
        self._n_pred = 0
        self._n_events = self._n_notes = 0
        self.error: str | None = None

    def start(self) -> "LiveView":
        fg = self.fg
        self._ctx = fg.Context()
        try:
            self._server = fg.start_server(name="exotraj", host=self.host, port=self.port, context=self._ctx)
        except Exception as e:  # the port taken, no permission
            raise ExotrajError(f"--live {self.host}:{self.port}: cannot start the WebSocket server ({e})") from None
        self.port = self._server.port
        schemas = {t: self.topics.schema(t) for t in self.topics.topics}
        schemas.update({"/exo/prediction": PREDICTION_SCHEMA, "/exo/events": EVENT_SCHEMA})
        for topic, schema in schemas.items():
            self._channels[topic] = self._channel(topic, schema)
        self.t0_ns = time.time_ns()
        self._thread = threading.Thread(target=self._work, name="exotraj-live", daemon=True)
        self._thread.start()
        return self

    def _channel(self, topic: str, schema: dict):
        # named as in the MCAP file ("exo.torque"); a bare dict schema gets a random name
        sch = self.fg.Schema(name=topic.strip("/").replace("/", "."), encoding="jsonschema",
                             data=json.dumps(schema).encode())
        return self.fg.Channel(topic, schema=sch, message_encoding="json", context=self._ctx)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _latest_row(self) -> np.ndarray | None:
        """The last committed row (the tick thread swaps chunks; a row read mid-swap is skipped)."""
        rec = self.loop.recorder
        r, cur = rec.r, rec.cur
        if r > 0:
            row = cur[r - 1].copy()
        elif rec.last_chunk is not None:
            row = rec.last_chunk[-1].copy()
        else:
            return None
        return row if row[self._tick_col] == row[self._tick_col] else None

    def publish_once(self) -> int:
        """Publish the latest row (if new), the newest prediction and new events; messages sent."""
        n = 0
        row = self._latest_row()
        if row is not None and row[self._tick_col] > self._last_tick:
            self._last_tick = row[self._tick_col]
            t = self.t0_ns + int(row[self._tick_col] * self.loop.timing.dt * 1e9)
            for topic, msg in self.topics.messages(row):
                self._channels[topic].log(msg, log_time=t)
                n += 1
        preds = self.loop.predictions
        if len(preds) > self._n_pred:
            self._n_pred = len(preds)
            base, session, pred = preds[-1]
            self._channels["/exo/prediction"].log(prediction_message(base, session, pred, self.loop.timing.dt))
            n += 1
        for kind, items, attr in (("fault", self.loop.safety.events, "_n_events"),
                                  ("note", self.loop.safety.notes, "_n_notes")):  # as in the MCAP file
            while getattr(self, attr) < len(items):
                e = items[getattr(self, attr)]
                self._channels["/exo/events"].log({"tick": int(e["tick"]), "kind": kind, "reason": str(e["reason"])})
                setattr(self, attr, getattr(self, attr) + 1)
                n += 1
        self.published += n
        return n

    def _work(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self.publish_once()
            except Exception as e:  # the live view must never take the run down
                self.error = f"{type(e).__name__}: {e}"

    def stop(self) -> dict:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2)
        try:
            self.publish_once()  # the final state
        except Exception as e:
            self.error = self.error or f"{type(e).__name__}: {e}"
        if self._server is not None:
            self._server.stop()
        return {"url": self.url, "messages_published": self.published, "rate_hz": round(1.0 / self.period, 3),
                "error": self.error}
