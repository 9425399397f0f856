"""The learning laws on known linear systems, independent of the SITL."""

import numpy as np
import pytest

from ilc_companion import frames, laws, learning

N = 40
T = np.arange(N) * 0.5
REFERENCE = np.c_[np.sin(0.3 * T), np.sin(0.3 * T) * np.cos(0.3 * T), np.ones(N), np.zeros(N)]
DISTURBANCE = np.c_[0.08 + 0.03 * np.sin(0.7 * T), -0.05 + 0.02 * np.cos(0.4 * T), np.zeros(N)]


def second_order_markov(n=N, wn=1.53, zeta=0.32, period=1.0, dt=1e-3):
    """Markov parameters of a held row through an under-damped loop, sampled at row ends."""
    x = v = 0.0
    ends = []
    per_row = int(round(period / dt))
    for k in range(n * per_row):
        a = wn * wn * (1.0 - x) - 2 * zeta * wn * v
        v += a * dt
        x += v * dt
        if (k + 1) % per_row == 0:
            ends.append(x)
    return np.diff(np.r_[0.0, ends])


def lagged_markov(n=N, wn=1.53, zeta=0.32, lag=0.3, period=1.0, dt=1e-3):
    """The same loop behind a first-order lag (the attitude loop): sampled at 1 row/s it has a
    zero outside the unit circle, near -1.4, as the SITL's loop has."""
    x = v = command = 0.0
    ends = []
    per_row = int(round(period / dt))
    for k in range(n * per_row):
        command += (1.0 - command) * dt / lag
        a = wn * wn * (command - x) - 2 * zeta * wn * v
        v += a * dt
        x += v * dt
        if (k + 1) % per_row == 0:
            ends.append(x)
    return np.diff(np.r_[0.0, ends])


class Plant:
    """y = G u + d (+ noise) on x and y; z follows its row exactly. u and y have their start row
    (the hover and its sample), d is felt at the rows."""

    def __init__(self, markov, noise=0.0, seed=0, spring=None):
        self.g = laws.lifted(markov, N)
        if spring is not None:  # a disturbance that depends on position: Δy = G (Δu - κ M Δy)
            self.g = np.linalg.solve(np.eye(N + 1) + self.g @ (spring[:, None] * laws.where_flown(N)), self.g)
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    def fly(self, u):
        y = np.empty((N + 1, 3))
        for axis in range(2):
            y[:, axis] = self.g @ u[:, axis] + np.r_[0.0, DISTURBANCE[:, axis]] + self.rng.normal(0, self.noise, N + 1)
        y[:, 2] = u[:, 2] + self.rng.normal(0, self.noise, N + 1)
        return y


# The options these tests were written for, before the laws' defaults became the settings tuned on
# the bundled SITL: the unfiltered first step, a time-invariant model, no averaging.
UNTUNED = {"p-type": {}, "p-type-filtered": {"lead": 0, "q_bandwidth": 0.5},
           "norm-optimal": {"weight": 0.05, "memory": 10, "lead": 1, "q_bandwidth": 0.5, "path_gain": False,
                            "average": 1}}


def untuned(law, options=None):
    return laws.create(law, {**UNTUNED[law], **(options or {})})


def session(plant, law, gain, options=None, flights=6):
    u = laws.initial_table(REFERENCE)
    tables, positions, errors, mse = [], [], [], []
    for _ in range(flights):
        y = plant.fly(u)
        e = np.c_[REFERENCE[:, :3] - y[1:], np.zeros(N)]
        tables.append(u), positions.append(y), errors.append(e)
        mse.append(float(np.mean(e[:, :3] ** 2)))
        u, _ = untuned(law, options).next_table(tables, positions, errors, gain, REFERENCE)
    return np.array(mse)


def test_p_type_contracts_by_one_minus_gain_times_loop_gain():
    # A static loop y = 0.8 u + d: each P-type step leaves exactly |1 - 0.2 * 0.8| of the error.
    plant = Plant(np.r_[0.8, np.zeros(N - 1)])
    mse = session(plant, "p-type", [0.2, 0.2, 0.0, 0.0])
    ratios = mse[1:] / mse[:-1]
    np.testing.assert_allclose(ratios, (1 - 0.2 * 0.8) ** 2, rtol=1e-9)


def test_p_type_is_the_published_formula():
    u = laws.initial_table(REFERENCE) + 0.01
    e = np.random.default_rng(1).normal(size=(N, 4))
    learned = laws.p_type(u, e, [0.2, 0.2, 0, 0])
    np.testing.assert_array_equal(learned[1:], u[1:] + e * [0.2, 0.2, 0, 0])
    np.testing.assert_array_equal(learned[0], learned[1])  # the drone waits at its first waypoint


def test_time_shift_lets_p_type_learn_a_delayed_loop():
    # A loop whose row shows up one row late: without the lead the learning diverges. With it,
    # every row but row 0 is learned; row 0 is the hover before the start, and the table's row 0
    # also has to put the vehicle where row 1 wants it, so row 0 keeps r0 - r1 + d1 - d0.
    delayed = Plant(np.r_[0.0, 1.0, np.zeros(N - 2)])
    plain = session(delayed, "p-type-filtered", [0.5, 0.5, 0, 0], {"lead": 0}, flights=8)
    shifted = session(delayed, "p-type-filtered", [0.5, 0.5, 0, 0], {"lead": 1}, flights=8)
    left = REFERENCE[0, :2] - REFERENCE[1, :2] + DISTURBANCE[1, :2] - DISTURBANCE[0, :2]
    unreachable = np.sum(left ** 2) / (3 * N)  # row 0's error, in the MSE
    assert shifted[-1] == pytest.approx(unreachable, rel=0.02) and shifted[-1] < 0.05 * shifted[0]
    assert plain[-1] > 10 * shifted[-1] and plain[-1] > plain[3]  # diverging


def test_norm_optimal_identifies_the_loop_and_reaches_the_noise_floor():
    noise = 0.003
    plant = Plant(second_order_markov(), noise=noise, seed=2)
    mse = session(plant, "norm-optimal", [0.5, 0.5, 0, 0], {"weight": 0.05, "memory": 12})
    floor = noise ** 2  # per axis, every axis has the same noise
    assert mse[0] > 100 * floor
    assert mse[3] < 3 * floor and mse[5] < 2.5 * floor
    # And it beats the seed's law on the same plant by orders of magnitude.
    seed = session(Plant(second_order_markov(), noise=noise, seed=2), "p-type", [0.2, 0.2, 0, 0])
    assert mse[5] < seed[5] / 10


def test_converged_error_without_noise_is_zero():
    plant = Plant(second_order_markov())
    mse = session(plant, "norm-optimal", [0.5, 0.5, 0, 0], {"weight": 0.001, "memory": 40}, flights=8)
    assert mse[-1] < 1e-10


def test_a_start_of_its_own_removes_the_sampling_zero():
    # With the start tied to row 0 the lagged loop's lifted map is square and nearly singular: an
    # alternating error at the first rows needs a table that grows without bound to remove. With
    # the start learned as a row of its own, no direction is out of reach.
    h = lagged_markov()
    assert np.min(np.abs(np.roots(h[:12]))) < 1 < np.max(np.abs(np.roots(h[:12])))
    g = laws.lifted(h, N)[1:]  # the samples at the ends of the rows
    tied = g[:, 1:].copy()
    tied[:, 0] += g[:, 0]  # the same flights with the start always at row 0
    assert np.linalg.svd(tied, compute_uv=False)[-1] < 0.005 < 0.02 < np.linalg.svd(g, compute_uv=False)[-1]
    mse = session(Plant(h), "norm-optimal", [0.5, 0.5, 0, 0], {"weight": 0.001, "memory": 40}, flights=8)
    assert mse[-1] < 1e-8


# A disturbance that depends on position: the loop's static gain 1/(1 + κ) runs from 0.7 to 1.7
# along the path, as in the SITL's `lab` room.
SPRING = 0.4 * np.sin(np.linspace(0, 3 * np.pi, N + 1))


def test_path_gain_learns_a_loop_whose_gain_changes_along_the_path():
    plant = lambda: Plant(lagged_markov(), spring=SPRING)  # noqa: E731
    options = {"weight": 0.01, "memory": 12}
    time_invariant = session(plant(), "norm-optimal", [0.8, 0.8, 0, 0], options, flights=6)
    along_the_path = session(plant(), "norm-optimal", [0.8, 0.8, 0, 0], {**options, "path_gain": True}, flights=6)
    assert along_the_path[5] < 1e-8 < 1e-6 < time_invariant[5]
    assert along_the_path[3] < time_invariant[3] / 100


@pytest.mark.slow  # hundreds of noisy sessions
def test_averaging_flights_halves_the_noise_carried_into_the_next_table():
    noise = 0.002
    def settled(average):  # MSE over flights 4-9, 8 noise draws
        options = {"weight": 0.01, "memory": 12, "path_gain": True, "average": average}
        return np.mean([session(Plant(lagged_markov(), noise=noise, seed=seed, spring=SPRING), "norm-optimal",
                                [0.8, 0.8, 0, 0], options, flights=10)[4:] for seed in range(8)])
    one, three = settled(1), settled(3)
    # Each table passes on the noise of the flights it learned from: the latest one's, or a
    # weighted mean of three, whose variance is 0.42 of one flight's.
    assert noise ** 2 < three < 0.9 * one < 1.8 * noise ** 2


def test_markov_parameters_are_recovered_from_two_flights():
    h = second_order_markov()[:10]
    g = laws.lifted(h, N)
    u0 = np.random.default_rng(3).normal(size=N + 1)
    u1 = u0 + np.random.default_rng(4).normal(size=N + 1)
    found = laws.fit_markov(laws.consecutive_differences([u0, u1], [g @ u0 + 0.3, g @ u1 + 0.3]), memory=10,
                            ridge=0.0)
    np.testing.assert_allclose(found, h, atol=1e-9)
    with pytest.raises(laws.LawError, match="identical tables"):
        laws.fit_markov(laws.consecutive_differences([u0, u0], [g @ u0, g @ u0]), memory=10)


def test_zero_phase_filter_keeps_phase_and_cuts_high_frequencies():
    j = np.arange(400)
    pulse = np.exp(-0.5 * ((j - 200) / 8.0) ** 2)[:, None]
    filtered = laws.zero_phase_lowpass(pulse, 0.05)
    assert filtered.argmax() == 200  # no delay
    np.testing.assert_allclose(laws.zero_phase_lowpass(np.ones((50, 1)), 0.1), 1.0)
    slow = np.sin(2 * np.pi * 0.01 * j)[:, None]
    fast = np.sin(2 * np.pi * 0.25 * j)[:, None]
    mid = slice(100, 300)
    assert np.abs(laws.zero_phase_lowpass(slow, 0.1)[mid]).max() > 0.95
    assert np.abs(laws.zero_phase_lowpass(fast, 0.05)[mid]).max() < 0.05
    at_cutoff = np.sin(2 * np.pi * 0.1 * j)[:, None]
    assert np.abs(laws.zero_phase_lowpass(at_cutoff, 0.1)[mid]).max() == pytest.approx(0.5, abs=0.05)


def test_a_law_without_options_is_the_one_tuned_on_the_bundled_sitl():
    # The settings the README's seed-reproduction figures were flown with (benchmarks/reproduce_seed.py
    # wrote them into its missions before they were the laws' defaults).
    assert laws.create("p-type").as_options() == {} and laws.PType.default_gain == (0.2, 0.2, 0.0, 0.0)
    assert laws.create("p-type-filtered").as_options() == {"lead": 0, "q_bandwidth": 0.3}
    assert laws.PTypeFiltered.default_gain == (0.8, 0.8, 0.0, 0.0)
    assert laws.create("norm-optimal", None).as_options() == {
        "weight": 0.01, "memory": 8, "lead": 0, "q_bandwidth": 0.3, "path_gain": True, "average": 3,
        "shared_xy": True}
    assert laws.NormOptimal.default_gain == (0.8, 0.8, 0.0, 0.0)


@pytest.mark.parametrize("law, options, says", [
    ("p-type-filtered", {"gamma": 1}, "law p-type-filtered has no option 'gamma' (it takes: lead, q_bandwidth)"),
    ("p-type", {"lead": 1}, "law p-type has no option 'lead' (it takes: none)"),
    ("p-type-filtered", {"q_bandwidth": 0.9}, "law p-type-filtered option q_bandwidth: 0.9 is out of "
                                              "range (expected 0.01 to 0.5 cycles/row)"),
    ("norm-optimal", {"average": 0}, "law norm-optimal option average: 0 is out of range (expected 1 to 10 flights)"),
    ("p-type-filtered", {"lead": 1.5}, "law p-type-filtered option lead: expected a whole number, got 1.5 (float)"),
    ("norm-optimal", {"weight": float("nan")}, "law norm-optimal option weight: expected a finite number, got nan"),
    ("norm-optimal", {"path_gain": 1}, "law norm-optimal option path_gain: expected true or false, got 1 (int)"),
    ("pid", {}, "unknown learning law 'pid'; choose one of p-type, p-type-filtered, norm-optimal"),
])
def test_a_bad_law_or_option_is_one_line_naming_what_is_allowed(law, options, says):
    with pytest.raises(laws.LawError) as raised:
        laws.create(law, options)
    assert str(raised.value) == says
    assert raised.value.option == (None if law == "pid" else next(iter(options)))


def test_a_law_registered_later_is_created_by_name(monkeypatch):
    from dataclasses import dataclass

    monkeypatch.setattr(laws, "LAWS", dict(laws.LAWS))

    @laws.register
    @dataclass(frozen=True)
    class Halving(laws.Law):
        """u_{k+1} = u_k + Γ e_k / 2."""

        name = "halving"
        share: float = laws.option(0.5, 0.0, 1.0, "", "share of the P-type step taken")

        def learn(self, tables, positions, errors, gain, reference):
            return laws.p_type(tables[-1], errors[-1], gain * self.share), {}

    assert laws.create("halving", {"share": 0.25}) == Halving(0.25)
    with pytest.raises(laws.LawError, match="choose one of p-type, p-type-filtered, norm-optimal, halving$"):
        laws.create("pid")
    u = laws.initial_table(REFERENCE)
    error = np.ones((N, 4))
    table, _ = laws.create("halving").next_table([u], [], [error], [0.2, 0.2, 0, 0], REFERENCE)
    np.testing.assert_allclose(table[1:] - u[1:], error * [0.1, 0.1, 0, 0])


def history(plant, law, gain, options=None, flights=6):
    """(tables, positions, errors) of a session, for the estimates made from them."""
    u = laws.initial_table(REFERENCE)
    tables, positions, errors = [], [], []
    for _ in range(flights):
        y = plant.fly(u)
        tables.append(u), positions.append(y), errors.append(np.c_[REFERENCE[:, :3] - y[1:], np.zeros(N)])
        u, _ = untuned(law, options).next_table(tables, positions, errors, gain, REFERENCE)
    return tables, positions, errors


def test_noise_floor_from_flights_brackets_the_noise_from_above():
    # Each flight adds white noise of 2 cm: the MSE no table removes is its variance, 4e-4 m^2.
    noise = 0.02
    tables, positions, _ = history(Plant(lagged_markov(), noise=noise, seed=3), "norm-optimal", [0.8, 0.8, 0, 0],
                                   {"weight": 0.01}, flights=7)
    floor = laws.noise_floor_from_flights(tables, positions)
    assert noise ** 2 * 0.7 < floor < noise ** 2 * 1.6
    assert laws.noise_floor_from_flights(tables[:1], positions[:1]) is None


def test_norm_optimal_does_not_trust_a_model_fitted_to_noise():
    # A vehicle whose flights differ by noise alone (a GPS-class estimate, 30 cm) and barely by what
    # the tables change: the identified model explains nothing, so the law takes its filtered step
    # instead of inverting a model of the noise (which fitted a path gain at its bound before).
    plant = Plant(np.zeros(N), noise=0.3, seed=5)
    gain = [0.5, 0.5, 0, 0]
    options = {"weight": 0.01, "path_gain": True, "lead": 0, "q_bandwidth": 0.3}
    tables, positions, errors = history(plant, "norm-optimal", gain, options, flights=3)
    step, info = untuned("norm-optimal", options).next_table(tables, positions, errors, gain, REFERENCE)
    safe = laws.p_type_filtered(tables[-1], errors[-1], gain, REFERENCE, lead=0, q_bandwidth=0.3)
    assert any("p-type-filtered step used" in reason for reason in info["rejected"]), info
    np.testing.assert_allclose(step[:, :2], safe[:, :2])


def test_norm_optimal_keeps_a_model_that_explains_the_flights():
    tables, positions, errors = history(Plant(lagged_markov(), noise=0.002), "norm-optimal", [0.8, 0.8, 0, 0],
                                        {"weight": 0.01, "path_gain": True}, flights=3)
    _, info = untuned("norm-optimal", {"weight": 0.01, "path_gain": True}).next_table(
        tables, positions, errors, [0.8, 0.8, 0, 0], REFERENCE)
    assert "rejected" not in info and info["explained"]["x/y"] > 0.9, info


# ---- what a learning step costs (issue 19, item 4) ----------------------------------------------


@pytest.mark.slow  # two steps at 400 rows, each in a process of its own
def test_norm_optimal_s_step_holds_no_more_for_more_flights():
    """The step's least-squares problems are summed flight by flight: 15 flights need no more memory
    than 3 (it used to stack every flight's (N + 1)^2 matrix: 74.5 GiB at 100,000 rows)."""
    from step_memory import measure

    few, many = measure("norm-optimal", 400, 3), measure("norm-optimal", 400, 15)
    square = 8 * 401 ** 2  # bytes of one (N + 1) x (N + 1) matrix
    assert many["added"] <= few["added"] + 2 * square, (few, many)


@pytest.mark.slow  # one step of every law at its largest table, each in a process of its own
@pytest.mark.parametrize("law, flights", [(name, 3) for name in laws.LAWS] + [("norm-optimal", 12)])
def test_a_law_s_step_at_its_row_limit_holds_no_more_than_it_states(law, flights):
    from step_memory import measure

    from ilc_companion.missions import MAX_ROWS

    rows = min(laws.create(law).row_limit(), MAX_ROWS)  # what a mission that loads may give it
    measured = measure(law, rows, flights)
    assert measured["added"] <= measured["stated"] <= laws.STEP_MEMORY_LIMIT, (rows, measured)
    if measured["stated"] > 4 * laws.STEP_OVERHEAD:  # a step of megabytes reuses what the process freed before
        # and the statement is a bound, not a figure of speech: within 4 x of what the step takes
        assert measured["stated"] <= 4 * measured["added"], (rows, measured)


def test_a_law_states_its_cost_and_refuses_a_table_over_it():
    for name in laws.LAWS:
        law = laws.create(name)
        limit = law.row_limit()
        assert law.step_memory(limit) <= laws.STEP_MEMORY_LIMIT
        assert law.cost_problem(limit) is None
        problem = law.cost_problem(limit + 1)
        assert problem and f"at most {limit} rows" in problem and "\n" not in problem, problem
    # memory grows with the square of the rows for norm-optimal, linearly for the P-type laws
    big = laws.create("norm-optimal")
    assert big.step_memory(1000) - big.step_memory(500) > 3 * (big.step_memory(500) - big.step_memory(250))
    small = laws.create("p-type")
    assert small.step_memory(2000) - small.step_memory(1000) == pytest.approx(
        small.step_memory(1000) - small.step_memory(0), rel=0.01)


# ---- yaw is learned like the other axes (issue 20) ----------------------------------------------


def fly_yaw(markov, heading_offset, u):
    """The heading a yaw loop flies for table u (its Markov parameters, a constant offset), reported
    wrapped as an autopilot reports it. Like an autopilot it turns the short way to each setpoint:
    a table's yaw that wraps is no turn."""
    return frames.wrap_angle(laws.lifted(markov, N) @ np.unwrap(u[:, 3]) + heading_offset)


@pytest.mark.parametrize("law", list(laws.LAWS))
def test_every_law_learns_the_heading_through_the_wrap_and_leaves_x_y_z_as_they_were(law):
    """A nose that turns through +-180 degrees behind a lagging yaw loop: Γ over yaw learns its error
    (the shorter turn) with the laws' tuned options, and learning yaw changes no other axis's table."""
    reference = REFERENCE.copy()
    reference[:, 3] = frames.wrap_angle(2.5 + 0.1 * np.arange(N))  # through +pi at row 7, wrapped
    markov = second_order_markov()
    plant = Plant(markov)
    learned_gain = {"p-type": 0.2, "p-type-filtered": 0.8, "norm-optimal": 0.8}[law]
    start_and_rows = laws.initial_table(reference)

    def fly(yaw_gain, flights=6):
        tables, positions, errors, yaw_rms = [start_and_rows], [], [], []
        for _ in range(flights):
            u = tables[-1]
            flown = np.c_[plant.fly(u), fly_yaw(markov, 0.05, u)]
            # What the learning loop gives a law: the flown yaw within half a turn of the reference.
            flown[:, 3] = start_and_rows[:, 3] + frames.wrap_angle(flown[:, 3] - start_and_rows[:, 3])
            error = learning.row_errors(reference, flown)
            positions.append(flown), errors.append(error)
            yaw_rms.append(float(np.sqrt(np.mean(error[:, 3] ** 2))))
            tables.append(laws.create(law).next_table(tables, positions, errors,
                                                      [0.5, 0.5, 0.0, yaw_gain], reference)[0])
        return np.array(tables), np.array(yaw_rms)

    with_yaw, yaw_rms = fly(learned_gain)
    without_yaw, still = fly(0.0)
    assert yaw_rms[0] > 0.04  # the lag and the offset, not a wrap read as a turn (that would be ~6 rad)
    assert yaw_rms[-1] < 0.5 * yaw_rms[0], yaw_rms
    np.testing.assert_array_equal(without_yaw[:, :, 3],
                                  np.broadcast_to(start_and_rows[:, 3], without_yaw[:, :, 3].shape))
    np.testing.assert_allclose(still, still[0])  # nothing learned, nothing changed
    np.testing.assert_array_equal(with_yaw[:, :, :3], without_yaw[:, :, :3])


def test_norm_optimal_with_a_flight_whose_yaw_was_not_measured_takes_the_filtered_step_on_yaw():
    """A run resumed from rows files of an earlier release has no yaw to identify a model from."""
    plant = Plant(second_order_markov())
    gain = [0.5, 0.5, 0.0, 0.8]
    tables, positions, errors = [laws.initial_table(REFERENCE)], [], []
    for measured in (False, True, True):
        flown = np.c_[plant.fly(tables[-1]), tables[-1][:, 3] + 0.05 if measured else np.full(N + 1, np.nan)]
        positions.append(flown), errors.append(learning.row_errors(REFERENCE, flown))
        step, info = laws.create("norm-optimal").next_table(tables, positions, errors, gain, REFERENCE)
        tables.append(step)
    filtered = laws.create("p-type-filtered").next_table(tables[:-1], positions, errors, gain, REFERENCE)[0]
    np.testing.assert_allclose(step[:, 3], filtered[:, 3])
    assert any("yaw was not measured" in reason for reason in info["rejected"]), info
    assert np.all(np.isfinite(step))
