"""The pure checks a flight makes before it streams: still at the start, and what the vehicle said."""

import time

import numpy as np

from ilc_companion.settle import SettleDetector
from ilc_companion.link.status import Sample, VehicleStatus
from ilc_companion.missions import load_mission
from ilc_companion.progress import format_mse


def hover(detector_of, positions, rate=50.0):
    """Feed reports at `rate` Hz; True once the detector passes."""
    reports = iter(positions)
    state = {}
    detector = detector_of(lambda: state["sample"])
    for i, p in enumerate(reports):
        state["sample"] = Sample(i / rate, np.asarray(p, dtype=float), np.zeros(3))
        if detector():
            return detector, True
    return detector, False


def test_a_still_hover_far_from_the_start_does_not_count_as_settled():
    mission = load_mission("lemniscate")
    start = np.array([0.0, 0.0, -1.0])
    still_but_off = [start + [0.9, 0.0, 0.0]] * 200  # a GPS estimate that wandered 0.9 m off
    detector, settled = hover(lambda latest: SettleDetector(mission, start, latest), still_but_off)
    assert not settled
    message = detector.explain()
    assert "0.90 m from the start" in message and "distance over the limit" in message, message
    _, settled = hover(lambda latest: SettleDetector(mission, start, latest), [start + [0.2, 0, 0]] * 200)
    assert settled  # a steady draught holds it a little off: that is the hover every flight starts from


def test_settle_message_says_what_was_asked_and_what_was_measured():
    mission = load_mission("lemniscate")
    start = np.zeros(3)
    rng = np.random.default_rng(0)
    wandering = start + rng.normal(0, 0.1, (300, 3))
    detector, settled = hover(lambda latest: SettleDetector(mission, start, latest), wandering)
    assert not settled
    message = detector.explain()
    assert "asked for a spread within 0.05 m" in message and "measured spread" in message
    assert "(spread, drift over the limit)" in message and "lemniscate-gps" in message


def test_the_hover_noise_of_a_settled_window_is_measured():
    mission = load_mission("lemniscate")
    start = np.zeros(3)
    rng = np.random.default_rng(1)
    detector, settled = hover(lambda latest: SettleDetector(mission, start, latest),
                              start + rng.normal(0, 0.004, (300, 3)))
    assert settled
    assert 0.5 * 0.004 ** 2 < detector.hover_noise < 2 * 0.004 ** 2


def test_only_what_the_vehicle_said_lately_explains_what_it_just_did():
    status = VehicleStatus()
    status.messages.append((time.monotonic() - 27.0, "Arming motors"))
    assert status.last_words() == ""
    status.said("Preflight Fail: heading estimate not stable")
    assert status.last_words() == "Preflight Fail: heading estimate not stable"


def test_mse_prints_three_significant_digits():
    assert format_mse(2.8e-6) == "2.80e-06"
    assert format_mse(0.015873) == "0.0159"
    assert format_mse(0.0100212) == "0.0100"
    assert format_mse(0.0018412) == "0.00184"
