"""The live stream, seen by a real WebSocket client speaking Foxglove's protocol."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import math
import signal
import socket
import struct
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from rfgraph.cli import main
from rfgraph.errors import LiveError
from rfgraph.estimation.home import home_vector
from rfgraph.estimation.online import EmitterState, Estimate
from rfgraph.live import LiveStream, Pacer

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _estimate(stamp: float, x: float) -> Estimate:
    pose = gtsam.Pose3(gtsam.Rot3.Yaw(0.5), np.array([x, 40.0, 10.0]))
    cov = np.diag([1e-4, 1e-4, 1e-3, 4.0, 4.0, 1.0])
    emitters = {
        "e1": EmitterState("ok", np.array([50.0, -20.0, 2.0]), np.diag([9.0, 4.0, 1.0])),
        "e2": EmitterState("unobservable", reason="heard by one drone only"),
    }
    return Estimate(stamp, {"d1": pose}, emitters, {"d1": home_vector(pose.matrix(), cov)})


def _decoder(channel: dict):
    """A protobuf message class from an advertised channel's schema (a FileDescriptorSet)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


class Client:
    """A minimal Foxglove WebSocket client: advertisements, subscriptions, message data."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.channels: dict[int, dict] = {}
        self.subscribed: dict[int, dict] = {}  # subscription id -> channel
        self.time_ns = -1

    async def read(self, timeout: float = 1.0):
        """The next message data as (channel, log_time, payload); handles text ops."""
        while True:
            raw = await asyncio.wait_for(self.ws.recv(), timeout)
            if isinstance(raw, str):
                op = json.loads(raw)
                if op["op"] == "advertise":
                    for c in op["channels"]:
                        self.channels[c["id"]] = c
                continue
            if raw[0] == 0x02:  # Time: the stamp of the newest update (ns)
                self.time_ns = struct.unpack_from("<Q", raw, 1)[0]
                continue
            assert raw[0] == 0x01  # MessageData
            sub, log_time = struct.unpack_from("<IQ", raw, 1)
            return self.subscribed[sub], log_time, raw[13:]

    async def drain(self, quiet_s: float = 0.3) -> list[tuple[dict, int, bytes]]:
        """Every message until none has come for ``quiet_s``."""
        got = []
        while True:
            try:
                got.append(await self.read(quiet_s))
            except TimeoutError:
                return got

    async def subscribe_all(self) -> None:
        new = [c for c in self.channels.values() if c not in self.subscribed.values()]
        subs = []
        for c in new:
            sid = len(self.subscribed) + 1
            self.subscribed[sid] = c
            subs.append({"id": sid, "channelId": c["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(0.1)  # the server takes the subscription before data arrives


def test_a_client_receives_and_decodes_every_topic() -> None:
    async def run() -> dict[str, tuple[int, object]]:
        with LiveStream(port=0, scene_interval_s=0.0) as live:  # every publish goes out
            async with websockets.connect(
                f"ws://127.0.0.1:{live.port}", subprotocols=SUBPROTOCOLS
            ) as ws:
                client = Client(ws)
                await client.drain()  # serverInfo, the advertisements made at start
                await client.subscribe_all()
                live.publish(_estimate(10.0, 100.0), latency_ms=4.5)
                channel, _, _ = await client.read(1.0)  # the first update, within a second
                first = {channel["topic"]} | {c["topic"] for c, _, _ in await client.drain()}
                await client.subscribe_all()  # and the drone's channels, advertised meanwhile
                live.publish(_estimate(11.0, 101.0), latency_ms=3.0)
                got = {}
                while len(got) < len(client.subscribed):
                    channel, log_time, payload = await client.read(1.0)
                    got[channel["topic"]] = (log_time, payload, channel)
                await client.drain()
                assert client.time_ns == 11_000_000_000
                assert first == {
                    "/estimate/emitters",
                    "/estimate/home",
                    "/estimate/update",
                    "/estimate/status",
                }
                assert client.time_ns == 11_000_000_000
                return got

    got = asyncio.run(run())
    assert set(got) == {
        "/estimate/d1/pose", "/estimate/d1/path", "/estimate/emitters", "/estimate/home",
        "/estimate/update", "/estimate/status",
    }  # fmt: skip
    decoded = {}
    for topic, (log_time, payload, channel) in got.items():
        assert log_time == 11_000_000_000
        if channel["encoding"] == "json":
            decoded[topic] = json.loads(payload)
        else:
            assert channel["encoding"] == "protobuf" and channel["schemaName"].startswith(
                "foxglove."
            )
            decoded[topic] = _decoder(channel).FromString(payload)
    pose = decoded["/estimate/d1/pose"]
    assert pose.frame_id == "base" and pose.pose.position.x == pytest.approx(101.0)
    assert len(decoded["/estimate/d1/path"].poses) == 2
    scene = decoded["/estimate/emitters"]
    assert [e.id for e in scene.entities] == ["emitter/e1"]  # e2 is not placed
    size = scene.entities[0].spheres[0].size
    np.testing.assert_allclose(sorted([size.x, size.y, size.z]), [4.0, 8.0, 12.0])  # 2 sigma
    (home,) = decoded["/estimate/home"].entities
    d = math.hypot(101.0, 40.0, 10.0)
    assert home.id == "home/d1" and home.arrows[0].shaft_length + home.arrows[
        0
    ].head_length == pytest.approx(d)
    update = decoded["/estimate/update"]
    assert update["stamp_s"] == 11.0 and update["latency_ms"] == 3.0 and update["updates"] == 2
    assert update["latencies_ms"] == [3.0]
    status = decoded["/estimate/status"]
    assert status["emitters"]["e2"] == {
        "status": "unobservable",
        "sigma3d_m": None,
        "reason": "heard by one drone only",
    }
    assert status["drones"]["d1"]["distance_m"] == pytest.approx(d)


def test_an_emitter_that_leaves_is_deleted_from_the_scene() -> None:
    with LiveStream(port=0) as live:
        live.publish(_estimate(1.0, 0.0))
        est = _estimate(2.0, 0.0)
        est.emitters["e1"] = EmitterState("unobservable", reason="retired")
        message = live._emitter_scene(est)
    schema = type(message).get_schema()
    channel = {"schema": base64.b64encode(schema.data), "schemaName": schema.name}
    scene = _decoder(channel).FromString(message.encode())
    assert [d.id for d in scene.deletions] == ["emitter/e1"] and not scene.entities


def test_a_port_in_use_is_one_clear_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(LiveError, match=f"127.0.0.1:{port}.*in use"):
            LiveStream(port=port)


def test_pacer_holds_the_replay_to_its_speed() -> None:
    slept: list[float] = []
    pacer = Pacer(2.0, sleep=slept.append)
    pacer.wait(10.0)
    pacer.wait(14.0)  # 4 s of log at twice real time: 2 s after the first
    assert slept and slept[0] == pytest.approx(2.0, abs=0.05)
    fast = Pacer(0.0, sleep=slept.append)
    fast.wait(0.0)
    fast.wait(100.0)
    assert len(slept) == 1
    with pytest.raises(LiveError):
        Pacer(-1.0)


# --- rfgraph solve --online --live ----------------------------------------------------------


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("live") / "flight.mcap"
    assert main(["simulate", "-o", str(path), "--duration", "30", "--seed", "3"]) == 0
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cli_streams_the_replay(short_log, tmp_path) -> None:
    port = _free_port()
    args = ["solve", str(short_log), "-o", str(tmp_path / "out"), "--online", "--live"]
    args += ["--port", str(port), "--speed", "5"]
    # the solve in a process of its own, as for a real viewer: in a thread of this one it
    # would hold the GIL that this client's event loop needs to read the stream
    solver = subprocess.Popen(
        [sys.executable, "-m", "rfgraph.cli", *args], stderr=subprocess.DEVNULL
    )

    async def watch() -> list[dict]:
        for _ in range(100):  # until the server is up
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS)
                break
            except OSError:
                await asyncio.sleep(0.1)
        async with ws:
            client = Client(ws)
            await client.drain(0.2)
            client.channels = {
                i: c for i, c in client.channels.items() if c["topic"] == "/estimate/update"
            }
            await client.subscribe_all()
            updates = []
            with contextlib.suppress(websockets.ConnectionClosed):  # the replay ended
                while True:
                    updates.append(json.loads((await client.read(5.0))[2]))
            return updates

    updates = asyncio.run(watch())
    assert solver.wait(timeout=60) == 0
    assert len(updates) >= 3
    stamps = [u["stamp_s"] for u in updates]
    assert stamps == sorted(stamps) and all(u["latency_ms"] > 0 for u in updates)
    assert (tmp_path / "out" / "report.json").exists()


def test_cli_port_in_use_is_one_line(short_log, tmp_path, capsys) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        args = ["solve", str(short_log), "-o", str(tmp_path / "o"), "--online", "--live"]
        assert main([*args, "--port", str(port)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rfgraph: error: cannot start the live stream")


def test_cli_live_needs_online(short_log, tmp_path, capsys) -> None:
    assert main(["solve", str(short_log), "-o", str(tmp_path / "o"), "--live"]) == 1
    assert "--online" in capsys.readouterr().err


def test_ctrl_c_stops_the_live_replay_cleanly(short_log, tmp_path) -> None:
    port = _free_port()
    cmd = [sys.executable, "-m", "rfgraph.cli", "solve", str(short_log), "-o", str(tmp_path)]
    cmd += ["--online", "--live", "--port", str(port), "--speed", "0.5"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()  # the stream is up
    assert f":{port}" in line, line

    async def first_update() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
            client = Client(ws)
            await client.drain(0.2)
            await client.subscribe_all()
            await client.read(30.0)  # the replay runs

    asyncio.run(first_update())
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    with socket.socket() as s:  # nothing listens there any more
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))


def test_speed_benchmark_measures_the_replay_with_a_viewer(short_log) -> None:
    bench = Path(__file__).resolve().parents[1] / "benchmarks"
    sys.path.insert(0, str(bench))  # kept while the viewer process starts: spawn passes it on
    try:
        import speed

        live = speed.child_replay(str(short_log), live=True)
        plain = speed.child_replay(str(short_log), live=False)
    finally:
        sys.path.remove(str(bench))
    assert live["updates"] == plain["updates"] > 0
    # at --speed 0 estimates go out at display rate: at least the first and the final, each
    # on every topic (poses, paths, emitters, home, status, update)
    assert live["messages_received"] >= 2 * 6
    assert live["realtime_factor"] > 0 and plain["realtime_factor"] > 0


def test_drone_channels_can_be_advertised_before_the_first_pose() -> None:
    async def run() -> set[str]:
        with LiveStream(port=0, drones=["d1"]) as live:
            live.advertise_drones(["d2"])
            async with websockets.connect(
                f"ws://127.0.0.1:{live.port}", subprotocols=SUBPROTOCOLS
            ) as ws:
                client = Client(ws)
                await client.drain(0.3)
                return {c["topic"] for c in client.channels.values()}

    topics = asyncio.run(run())
    assert {"/estimate/d1/pose", "/estimate/d1/path", "/estimate/d2/pose"} <= topics


def test_cli_negative_speed_is_one_line(short_log, tmp_path, capsys) -> None:
    args = ["solve", str(short_log), "-o", str(tmp_path / "o"), "--online", "--live"]
    assert main([*args, "--speed", "-1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rfgraph: error: --speed must be a finite number >= 0, not -1.0"]


def test_scenes_are_throttled_but_the_final_one_is_published(monkeypatch) -> None:
    """At --speed 0 the paths and ellipsoids go out at most every scene_interval_s; every
    pose goes out, and the final estimate's scene always does."""
    from rfgraph.datasets import preset, simulate
    from rfgraph.live import LiveStream, replay_live

    logged: list[str] = []
    records = simulate(preset("default", duration_s=30.0, seed=2)).records
    with LiveStream(port=0, scene_interval_s=3600.0) as stream:
        real = stream._out.log
        monkeypatch.setattr(
            stream._out, "log", lambda topic, *a, **k: (logged.append(topic), real(topic, *a, **k))
        )
        records_sent: list[dict] = []
        channel = stream._update

        class Recorder:  # a foxglove Channel's log is read-only: wrap the channel
            def log(self, msg: dict, **k) -> None:
                records_sent.append(msg)
                channel.log(msg, **k)

        monkeypatch.setattr(stream, "_update", Recorder())
        _, stats = replay_live(records, stream, speed=0.0)
    poses = [t for t in logged if t.endswith("/pose")]
    paths = [t for t in logged if t.endswith("/path")]
    emitters = [t for t in logged if t == "/estimate/emitters"]
    assert len(poses) == 2 * 3  # with the scene: the first update and the final one
    assert len(emitters) == 2  # the first update and the final one
    assert len(paths) == 2 * 3
    assert len(records_sent) == 2  # the update records, with every update's latency in them
    assert sum(len(m["latencies_ms"]) for m in records_sent) == stats["updates"]
