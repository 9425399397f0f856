"""Shared fixtures. The SITL-process fixtures live here; the in-process tests need none."""

import os

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 2 to the SITL

import pytest  # noqa: E402


NEEDS = ("slow", "sitl", "autopilot")  # what a test needs beyond this process, or its time


def pytest_collection_modifyitems(items):
    for item in items:
        if not any(item.get_closest_marker(need) for need in NEEDS):
            item.add_marker(pytest.mark.pure)


def pytest_configure(config):
    # SITLs keep their signing timestamps in the user's state folder: not the real one in tests.
    import tempfile

    os.environ.setdefault("XDG_STATE_HOME", tempfile.mkdtemp(prefix="ilc-test-state-"))
    import autopilots

    autopilots.keep_between_tests = True  # released by pytest_runtest_teardown


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    """An autopilot keeps the machine for the next test of this worker if it is one too."""
    yield
    if item.get_closest_marker("autopilot") and not (nextitem and nextitem.get_closest_marker("autopilot")):
        import autopilots

        autopilots.release_kept_machine()


HOLDS_A_SHARE = "ILC_TEST_HOLDS_A_SHARE"  # set while a test holds its share: a pytest it runs needs none


@pytest.fixture(autouse=True)
def _no_real_autopilot_beside(request, monkeypatch):
    """Every test but a real autopilot's shares the machine; an autopilot takes it alone
    (tests/autopilots.py says why)."""
    if request.node.get_closest_marker("autopilot") or os.environ.get(HOLDS_A_SHARE):
        yield
        return
    from autopilots import machine_alone, machine_shared

    share = machine_alone() if request.node.get_closest_marker("alone") else machine_shared()
    monkeypatch.setenv(HOLDS_A_SHARE, "1")
    try:
        yield
    finally:
        share.close()


@pytest.fixture
def mavlink_sitl(tmp_path):
    """Factory: start(speed=10, truth_log=False, **SitlProcess options) -> (MavClient, SitlProcess).

    The client binds its UDP port first and the SITL sends there; both are closed at teardown,
    the SITL with SIGTERM (then SIGKILL), whatever the test did.
    """
    from sitl_process import MavClient, SitlProcess

    opened = []

    def start(speed=10, truth_log=False, **options):
        client = MavClient(speed=100.0 if str(speed) == "max" else float(speed))
        opened.append(client.close)
        if truth_log:
            options["truth_log"] = tmp_path / "truth.csv"
        sitl = SitlProcess(api_port=client.port, speed=speed, **options)
        opened.append(sitl.stop)
        sitl.start()
        return client, sitl

    yield start
    for close in reversed(opened):
        close()


@pytest.fixture
def no_vehicle(monkeypatch):
    """Fail the test if fly gets as far as making a plant: opening a link, starting the bundled
    SITL or stepping it in-process (what it must refuse, it refuses first)."""
    from ilc_companion import commands

    def refuse(*args, **kwargs):
        raise AssertionError("fly went on to make a plant for what it must refuse")
    for name in ("_in_process_plant", "open_link", "SitlChildProcess"):
        monkeypatch.setattr(commands, name, refuse)
