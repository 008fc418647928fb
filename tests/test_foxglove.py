"""The Foxglove live view and the MCAP recording (rovernav.service.foxglove_view), checked with
independent readers: a WebSocket client of our own speaking the Foxglove protocol
(``foxglove.websocket.v1``, protobuf decoded from the advertised schemas) and the ``mcap``
package's reader."""

import asyncio
import base64
import json
import struct
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from rovernav.cli import main  # noqa: E402
from rovernav.service.foxglove_view import FoxgloveView  # noqa: E402
from rovernav.sim import SimConfig, run  # noqa: E402
from sitl.scenario import load_scenario, with_sensor  # noqa: E402

SCN = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
CHANNELS = {"/map": "foxglove.Grid", "/path": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform",
            "/tracks": "foxglove.SceneUpdate", "/dwa": "foxglove.SceneUpdate", "/scan": "foxglove.LaserScan",
            "/status": "foxglove.Log", "/gps": "foxglove.LocationFix"}


def _decoder(schema_b64: str, name: str):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_live_view_speaks_the_foxglove_protocol():
    view = FoxgloveView(serve="127.0.0.1:0")
    scn = with_sensor(load_scenario(SCN / "head_on.toml"), "scan")
    got: dict[str, list] = {}
    advertised: dict[str, dict] = {}

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"],
                                      max_size=None) as ws:
            assert ws.subprotocol in ("foxglove.websocket.v1", "foxglove.sdk.v1")
            print("subprotocol", ws.subprotocol)
            while set(CHANNELS) - set(advertised):
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg["op"] == "advertise":
                    advertised.update({c["topic"]: c for c in msg["channels"]})
            subs = {i: t for i, t in enumerate(("/map", "/path", "/tf", "/tracks", "/dwa", "/scan", "/status"))}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": advertised[t]["id"]} for i, t in subs.items()]}))
            decode = {t: _decoder(advertised[t]["schema"], advertised[t]["schemaName"]) for t in subs.values()}
            await asyncio.sleep(0.3)
            th = threading.Thread(target=lambda: run(scn, SimConfig(record=False), view=view), daemon=True)
            th.start()
            # read until the run has ended and its last messages are in: a 5 s gap while the run
            # goes on is a busy machine, not the end (a CI run beside two CPU-bound processes
            # stopped reading there, before the "arrived" status)
            give_up = time.monotonic() + 600.0      # a bound on a hung run only, not a wait
            while True:
                try:
                    data = await asyncio.wait_for(ws.recv(), 5)
                except asyncio.TimeoutError:
                    if th.is_alive() and time.monotonic() < give_up:
                        continue
                    break
                if isinstance(data, bytes) and data[0] == 0x01:          # message data
                    sub, _log_time = struct.unpack_from("<IQ", data, 1)
                    topic = subs[sub]
                    got.setdefault(topic, []).append(decode[topic].FromString(data[13:]))
                    if topic == "/status" and not th.is_alive() and "arrived" in got[topic][-1].message:
                        break
            th.join(30)

    try:
        asyncio.run(client())
    finally:
        view.close()
    for topic, schema in CHANNELS.items():
        assert advertised[topic]["schemaName"] == schema and advertised[topic]["encoding"] == "protobuf"
    assert len(got["/tf"]) > 100 and len(got["/scan"]) > 100 and len(got["/tracks"]) > 100
    tf0 = got["/tf"][0]
    assert tf0.parent_frame_id == "map" and tf0.child_frame_id == "base_link"
    assert abs(tf0.translation.x - scn.rover.start[0]) < 0.5 and abs(tf0.translation.y - scn.rover.start[1]) < 0.5
    grid = got["/map"][0]
    assert grid.column_count == 120 and len(grid.data) == 120 * 120 and grid.cell_size.x == 0.25
    assert got["/path"][0].entities[0].lines[0].points[-1].x == pytest.approx(scn.goal[0])
    assert any(len(u.entities[0].cylinders) >= 4 for u in got["/tracks"])         # the oncoming mover, predicted on
    assert "arrived" in got["/status"][-1].message
    assert len(got["/scan"][0].ranges) == scn.sensor.beams


def test_recording_reads_back_with_the_mcap_reader(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    assert main(["sim", str(SCN / "cross.toml"), "--sensor", "scan", "--record", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["success"]
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding) for c in summary.channels.values()}
        counts = Counter()
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            if channel.topic == "/mavlink/setpoint":
                rec = json.loads(message.data)
                assert {"v", "w", "sent_w", "state"} <= set(rec)
    for topic, schema in CHANNELS.items():
        if topic != "/gps":                                   # no EKF origin in the simulation
            assert topics[topic] == (schema, "protobuf"), topic
    assert topics["/mavlink/setpoint"][1] == "json" and topics["/inputs/scan"][1] == "json"
    ticks = counts["/tf"]
    assert ticks == counts["/mavlink/setpoint"] == counts["/inputs/pose"]     # one per control tick
    assert abs(ticks - res["time_s"] / 0.1) <= 2
    assert counts["/scan"] == counts["/inputs/scan"] and abs(counts["/scan"] - res["time_s"] * 10) <= 3
    assert counts["/path"] >= 1 and counts["/map"] >= res["time_s"] - 1 and counts["/status"] >= 2
    # and it renders (python -m rovernav.recording), decoded from the schemas the file carries
    from rovernav.recording import plot, read
    rec = read(out)
    assert len(rec["/tf"]) == ticks and rec["/status"][-1][1].message.startswith("arrived")
    assert plot(out, tmp_path / "run.png").stat().st_size > 10_000
