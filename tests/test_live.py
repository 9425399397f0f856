"""`fly --live`: a Foxglove WebSocket server carrying the recording's channels while it flies
(live.py); a client speaking Foxglove's protocol subscribes and gets them."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from flying import REPO, fly, only_run
from foxglove_client import FoxgloveClient, free_tcp_port

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from ilc_companion.live import LiveError, LiveView, parse_address  # noqa: E402


@pytest.mark.sitl
def test_fly_live_serves_poses_while_it_streams_and_a_stalled_client_delays_nothing(tmp_path):
    port = free_tcp_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", "lemniscate", "--iterations", "0",
         "--live", str(port), "--no-report", "--out", str(tmp_path / "runs"), "--json"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watcher = FoxgloveClient(port, ["/vehicle/pose", "/phase", "/iteration", "/reference/path", "/table"])
    stalled = FoxgloveClient(port, ["/vehicle/pose", "/vehicle/velocity", "/error", "/setpoint"], read=False)
    watcher.start()
    stalled.start()
    try:
        stdout, stderr = process.communicate(timeout=240)
    finally:
        if process.poll() is None:
            process.kill()
        time.sleep(0.2)
        watcher.stop.set()
        stalled.stop.set()
        watcher.join(10)
        stalled.join(10)
    assert process.returncode == 0, stderr
    assert watcher.problem is None and stalled.problem is None, (watcher.problem, stalled.problem)
    assert watcher.subprotocol == "foxglove.sdk.v1" and watcher.server_info["name"] == "ilc-companion"
    assert stalled.subscribed.is_set()
    # The exact-lockstep flight is the same flight with a client attached, the stalled one too.
    assert json.loads(stdout.splitlines()[-1])["iterations"][0]["mse"] == 0.016033367332622016
    phases = {data["message"]: log_time for topic, log_time, data, _ in watcher.received if topic == "/phase"}
    assert {"stream", "return"} <= set(phases), phases
    streamed = [(log_time, data, at) for topic, log_time, data, at in watcher.received
                if topic == "/vehicle/pose" and phases["stream"] <= log_time < phases["return"]]
    assert len(streamed) > 1000  # 43 s of stream at 50 Hz: not all need to come, most do
    assert all(data["frame_id"] == "world" and set(data["pose"]["position"]) == {"x", "y", "z"}
               for _, data, _ in streamed)
    # As the recording has them, on the same epoch (the flight is today, not in 1970)
    recording = only_run(tmp_path / "runs") / "flights" / "flight_000.mcap"
    from ilc_companion.recorder import read_messages, read_metadata

    boot = int(read_metadata(recording)["boot_epoch_ns"])
    recorded = {round(t * 1e9) + boot: data for _, t, data in read_messages(recording, topics=["/vehicle/pose"])}
    assert all(recorded.get(log_time) == data for log_time, data, _ in streamed[:200])
    assert abs(streamed[0][0] / 1e9 - time.time()) < 600
    iterations = [data for topic, _, data, _ in watcher.received if topic == "/iteration"]
    assert [entry["index"] for entry in iterations] == [0] and iterations[0]["mse"] == 0.016033367332622016
    assert any(topic == "/table" for topic, *_ in watcher.received)


def test_live_addresses_are_checked():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    for bad in ("0", "70000", "port", "host:"):
        with pytest.raises(LiveError, match="give a port"):
            parse_address(bad)


def test_a_live_port_taken_is_one_line_and_nothing_flies(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(LiveError, match=f"--live 127.0.0.1:{port}: cannot serve there"):
            LiveView("127.0.0.1", port)
        result = fly("--live", str(port), "--out", str(tmp_path / "runs"), timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "cannot serve there" in result.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_live_with_the_in_process_plant_is_refused(tmp_path):
    result = fly("--plant", "in-process", "--live", "--out", str(tmp_path / "runs"), timeout=60)
    assert result.returncode == 2 and "--live serves a vehicle's flight" in result.stderr, result.stderr


def test_nothing_is_sent_before_a_client_subscribes():
    live = LiveView("127.0.0.1", 0)
    try:
        assert not live.subscribed()
        live.publish("/vehicle/pose", 1, b"{}")  # no client: nothing to send, and no error
        client = FoxgloveClient(live.port, ["/vehicle/pose"])
        client.start()
        assert client.subscribed.wait(10)
        deadline = time.monotonic() + 10
        while not live.subscribed() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert live.subscribed()
        live.publish("/vehicle/pose", 7, b'{"n":1}')
        while not client.received and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [(topic, t, data) for topic, t, data, _ in client.received] == [("/vehicle/pose", 7, {"n": 1})]
        client.stop.set()
        client.join(5)
    finally:
        live.close()
