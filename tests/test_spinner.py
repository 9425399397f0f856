"""ilc_companion/link/lockstep.py's Spinner: each end of the exact lockstep polls for the other's
datagram for a short budget before it blocks, and stops polling while polling keeps missing (a
busy machine), trying again later."""

import time

from ilc_companion.link.lockstep import _MOST_SKIPPED, Spinner


def _after(polls: int):
    """A pending() that comes true at its `polls`-th call."""
    calls = []

    def pending() -> bool:
        calls.append(True)
        return len(calls) >= polls
    return pending, calls


def test_what_comes_within_the_budget_is_caught_by_polling():
    spinner = Spinner(budget=1.0)
    pending, calls = _after(50)
    assert spinner.poll(pending) and len(calls) == 50
    assert spinner.poll(_after(1)[0])  # and it keeps polling


def test_a_miss_costs_the_budget_and_then_whole_waits_block_at_once_for_longer_each_time():
    spinner = Spinner(budget=0.002)
    never = _after(10**9)
    started = time.monotonic()
    assert not spinner.poll(never[0])
    assert 0.002 <= time.monotonic() - started < 0.5  # bounded: it blocks after the budget
    skipped = []
    for _ in range(4):  # miss after miss: 1, 2, 4, 8 waits blocked at once before the next try
        pending, calls = _after(10**9)
        count = 0
        while True:
            if spinner.poll(pending):
                break
            if calls:  # it polled (and missed) again
                break
            count += 1
        skipped.append(count)
    assert skipped == [1, 2, 4, 8]


def test_catches_after_misses_bring_polling_back_step_by_step():
    spinner = Spinner(budget=0.001)
    for _ in range(3):  # three misses: the next miss would skip 8 waits
        while not spinner.poll(lambda: False) and spinner._skip:
            pass
    assert spinner._backoff == 8
    assert spinner.poll(_after(1)[0]) and spinner._backoff == 4  # a catch halves it
    assert spinner.poll(_after(1)[0]) and spinner._backoff == 2


def test_however_long_the_machine_stays_busy_it_tries_again():
    spinner = Spinner(budget=0.0)
    tries = 0
    for _ in range(20 * _MOST_SKIPPED):
        pending, calls = _after(10**9)
        spinner.poll(pending)
        tries += bool(calls)
    assert spinner._backoff == _MOST_SKIPPED
    assert tries >= 20 - 1  # at least one try each _MOST_SKIPPED waits once the backoff is full
