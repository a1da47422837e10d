"""Foxglove live (``--foxglove PORT``): a client speaking Foxglove's WebSocket protocol is
advertised the topics and schemas a recording of the same run has, and a client that subscribes
after the start still gets the world's static description.

The protocol is ``foxglove.websocket.v1``; foxglove-sdk's server names it ``foxglove.sdk.v1``
(the same messages, renamed; it refuses the old name), so the client offers both."""

import json
import math
import struct
import time

import pytest

from _live import LiveHarness

pytest.importorskip("foxglove", reason="pip install foxglove-sdk (cpad[live])")
ws_client = pytest.importorskip("websockets.sync.client")
pytest.importorskip("mcap")

SCENARIO = "examples/four_way.toml"


def _recorded(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}


def test_foxglove_live_advertises_the_recordings_topics(tmp_path):
    from sim2d.live.foxglove import FoxgloveLive
    from sim2d.runner import run_scenario

    run_scenario(SCENARIO, record=tmp_path / "run.mcap")
    recorded = _recorded(tmp_path / "run.mcap")
    fox = FoxgloveLive(port=0)
    try:
        h = LiveHarness(SCENARIO, factor=math.inf, sinks=(fox.publish,), setup=fox.attach)
        out = h.finish()
        fox.finish(out.to_dict())
        with ws_client.connect(f"ws://127.0.0.1:{fox.port}",
                               subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"],
                               open_timeout=10) as ws:
            assert ws.subprotocol in ("foxglove.websocket.v1", "foxglove.sdk.v1")
            channels, end = {}, time.monotonic() + 10
            info = None
            while time.monotonic() < end and set(channels) != set(recorded):
                msg = json.loads(ws.recv(timeout=5))
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            assert info is not None and info["name"] == "cpad"
            assert {t: c["schemaName"] for t, c in channels.items()} == recorded
            assert all(c["encoding"] == "json" for c in channels.values())
            # subscribing after the run: the latched world description comes again
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 7, "channelId": channels["/cpad/static"]["id"]}]}))
            end = time.monotonic() + 10
            while True:
                assert time.monotonic() < end, "no /cpad/static message after subscribing"
                msg = ws.recv(timeout=5)
                if isinstance(msg, bytes) and msg[0] == 1:
                    (sub,) = struct.unpack_from("<I", msg, 1)
                    doc = json.loads(msg[1 + 4 + 8:])
                    assert sub == 7 and doc["bounds"] == [0.0, 0.0, 40.0, 40.0]
                    break
        layout = fox.layout()
        assert "3D!cpad" in layout["configById"]
        assert set(layout["configById"]["3D!cpad"]["topics"]) == {"/scene", "/scene/static"}
    finally:
        fox.stop()
