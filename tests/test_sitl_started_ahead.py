"""The bundled SITL started ahead of its arguments (ilc_companion/sitl_child.py, `fly` without
--connect): given them later it is the SITL a fresh start gives, refusing what that refuses, and
one never given them stops at once."""

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from ilc_companion.link import lockstep
from ilc_companion.sitl_child import SitlChildProcess, SitlChildUsageError, SitlStartedAhead

from sitl_process import mavlink

pytestmark = pytest.mark.sitl


def _listening() -> socket.socket:
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", 0))
    companion.settimeout(10)
    return companion


def _answer_to_a_grant(companion: socket.socket, vehicle: tuple, granted_ms: int) -> int:
    parser, sender = mavlink.MAVLink(None), mavlink.MAVLink(None, 255, 190)
    companion.sendto(sender.named_value_int_encode(0, lockstep.NAME, granted_ms).pack(sender), vehicle)
    while True:
        for message in parser.parse_buffer(companion.recv(65535)) or ():
            if message.get_type() == "NAMED_VALUE_INT" and lockstep.is_lockstep(message):
                return message.value


def test_a_sitl_started_ahead_flies_with_the_arguments_it_is_given_later():
    ahead = SitlStartedAhead()
    started = ahead.process.pid
    companion = _listening()
    try:
        with SitlChildProcess(companion.getsockname()[1], "max", seed=3, lockstep="exact", ahead=ahead) as sitl:
            assert sitl.process.pid == started  # not a second SITL
            assert sitl.info["api_port"] == companion.getsockname()[1] and sitl.info["seed"] == 3
            assert _answer_to_a_grant(companion, ("127.0.0.1", sitl.info["bound"]["api"]), 500) == 500
        assert sitl.process.returncode is not None
        ahead.close()  # taken: closing it stops nothing more
    finally:
        companion.close()


def test_the_arguments_it_refuses_are_refused_in_the_same_words():
    with pytest.raises(SitlChildUsageError) as fresh:
        SitlChildProcess(_free_port(), "fast").start()
    ahead = SitlStartedAhead()
    started = ahead.process.pid
    refused = SitlChildProcess(_free_port(), "fast", ahead=ahead)
    with pytest.raises(SitlChildUsageError) as given_later:
        refused.start()
    assert refused.process.pid == started and ahead.process is None  # the one started ahead refused them
    assert str(given_later.value) == str(fresh.value) and "--speed" in str(fresh.value)


def test_a_signing_key_reaches_it_through_its_stdin_not_its_command_line():
    key = bytes(range(32))
    ahead = SitlStartedAhead()
    started = ahead.process.pid
    with SitlChildProcess(_free_port(), "max", signing_key=key, ahead=ahead) as sitl:
        assert sitl.process.pid == started and sitl.info["signing"] is True
        with open(f"/proc/{started}/cmdline", "rb") as command_line:
            assert command_line.read().split(b"\0")[-2] == b"--arguments-on-stdin"  # and nothing else


def test_one_never_given_its_arguments_stops_at_once():
    ahead = SitlStartedAhead()
    process = ahead.process
    started = time.monotonic()
    ahead.close()
    assert process.poll() is not None and time.monotonic() - started < 2
    ahead.close()  # twice is harmless


def test_a_sitl_that_died_before_it_was_given_its_arguments_is_started_afresh():
    ahead = SitlStartedAhead()
    ahead.process.kill()
    ahead.process.wait()
    with SitlChildProcess(_free_port(), "max", ahead=ahead) as sitl:
        assert sitl.info["api_port"] and sitl.alive()
    assert ahead.process is None


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as status:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in status)
    except FileNotFoundError:
        return True


def test_a_sitl_whose_starter_died_while_it_warmed_up_stops_by_itself():
    """The companion gave its arguments and was killed before the SITL read them: the SITL stops by
    itself all the same, as one started the usual way does."""
    starter = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        import os
        from ilc_companion.sitl_child import SitlChildProcess, SitlStartedAhead
        ahead = SitlStartedAhead()
        sitl = SitlChildProcess({_free_port()}, "max", lockstep="exact")
        process, _ = ahead.take(sitl.command, sitl.environment)
        print(process.pid, flush=True)
        os._exit(0)  # as a kill -9 would: nothing stops it
    """)], capture_output=True, text=True, timeout=60, check=True)
    orphan = int(starter.stdout)
    deadline = time.monotonic() + 30
    while not _gone(orphan):
        if time.monotonic() > deadline:
            os.kill(orphan, signal.SIGKILL)
            pytest.fail("the SITL outlived the program that started it by 30 s")
        time.sleep(0.1)


def test_fly_starts_its_sitl_ahead_and_flies_that_one(tmp_path, monkeypatch):
    from ilc_companion import cli

    taken = []
    original = SitlStartedAhead.take

    def take(self, command, environment):
        given = original(self, command, environment)
        taken.append(given is not None)
        return given

    monkeypatch.setattr(SitlStartedAhead, "take", take)
    code = cli.main(["fly", "--mission", "lemniscate", "--iterations", "0", "--no-report", "--quiet", "--gcs-port", "0",
                     "--out", str(tmp_path)])
    assert code == 0 and taken == [True]


def test_one_started_on_a_wrong_guess_is_stopped_before_the_session(monkeypatch):
    """An abbreviated --connect looks like a plain fly to the guess: the parsed arguments say no
    SITL is needed, and the one started ahead is gone before the session begins."""
    from ilc_companion import cli, commands

    started, seen = [], []
    original = SitlStartedAhead.__init__

    def start(self):
        original(self)
        started.append(self.process)

    def session(args):
        seen.append((args.sitl_ahead, [process.poll() for process in started]))
        return 0

    monkeypatch.setattr(SitlStartedAhead, "__init__", start)
    monkeypatch.setattr(commands, "fly", session)
    assert cli.main(["fly", "--conn", "udpin:127.0.0.1:9"]) == 0
    assert len(started) == 1 and seen == [(None, [-9])]


@pytest.mark.parametrize("argv, ahead", [
    (["fly"], True), (["fly", "--mission", "circle", "--speed", "2"], True),
    (["fly", "--connect", "udpin:127.0.0.1:1"], False), (["fly", "--plant", "in-process"], False),
    (["fly", "--help"], False), (["report", "runs/x"], False), (["sitl"], False)])
def test_only_a_fly_that_may_start_the_bundled_sitl_starts_one_ahead(argv, ahead):
    from ilc_companion import cli

    assert cli._may_start_the_bundled_sitl(argv) is ahead


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]

