"""Iterative Learning Control laws: pure numpy, arrays in and arrays out, no I/O.

A table u is N + 1 rows over (x, y, z, yaw) in the mission frame: row 0 is the start, the point the
vehicle hovers still at before the stream, and rows 1..N are the timed rows. The reference r is the
N timed rows; the first table is u_0 = [r(0); r] (`initial_table`). An error e_k is (N, 4): e_k(j)
is r(j) minus the position reported at the end of timed row j's hold.

p-type (the seed's eq. 17)
    u_{k+1}(j) = u_k(j) + Γ e_k(j), and the start follows timed row 0 (the seed's drone waits at
    its first waypoint). No model, no options. Converges on an axis when |1 - Γ g_0| < 1 for the
    loop's immediate response g_0 to a held row, and only while the later Markov parameters stay
    small against g_0, which slow waypoint rates give. The seed's Γ = diag(0.2, 0.2, 0, 0) is
    cautious: it removes about a fifth of the repeatable error per flight.

p-type-filtered (time shift plus zero-phase Q filter)
    u_{k+1} = r + Q[(u_k - r) + Γ e_k(· + d)], the start following timed row 0.
    `lead` d shifts the error d rows earlier (the row that caused an error is the one before it when
    the loop lags); `q_bandwidth` (cycles per row, 0 < b <= 0.5) low-passes the learned correction
    forwards and backwards, so no phase is added and noise above b is not learned. Use it at fast
    waypoint rates, where plain P-type learns the lag and noise along with the disturbance.

norm-optimal (model identified from the flights already flown)
    Δu = argmin ||e_k - G Δu||² + w ||Δu||²  =  (GᵀG + w I)⁻¹ Gᵀ e_k,   u_{k+1} = u_k + Δu
    G is the lifted N x (N + 1) map from a table to the sampled positions, one per learned axis,
    built from `memory` Markov parameters identified by least squares from the differences between
    flights (Δy_k = G Δu_k: the repeating disturbance cancels). The start has acted since long
    before the stream, so its column is the step response's remainder; each timed row acts from its
    own row on (lower-triangular Toeplitz). The start is learned as a row of its own: with the start
    tied to timed row 0, G is square and, at fast waypoint rates, nearly singular (the sampling zero
    of the loop, near -1.4 at 1 waypoint/s, leaves an alternating error at the first rows that no
    bounded table removes); the free start removes that direction. Until two flights exist there
    is no model: the first step is p-type-filtered with the mission's gain, whose non-zero entries
    also choose the axes learned.
    `weight` w trades speed against noise: 0 inverts the model (fastest, feeds each flight's
    non-repeatable noise straight into the next table), larger values learn less per flight.
    `shared_xy` (default true) fits one model to x and y together: they are the same loop.
    Use it when the error must reach the noise floor in a few flights.
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("x", "y", "z", "yaw")


class LawError(ValueError):
    pass


def initial_table(reference: np.ndarray) -> np.ndarray:
    """u_0: start at the reference's first row, then the reference."""
    reference = np.asarray(reference, dtype=float)
    return np.r_[reference[:1], reference]


def _start_at_first_row(timed: np.ndarray) -> np.ndarray:
    return np.r_[timed[:1], timed]


def _check(table: np.ndarray, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    table = np.asarray(table, dtype=float)
    error = np.asarray(error, dtype=float)
    if table.ndim != 2 or error.ndim != 2 or table.shape[1] != 4 or table.shape != (len(error) + 1, 4):
        raise LawError(f"table {table.shape} must be (N + 1, 4): the start and the rows of error {error.shape}")
    return table, error


def p_type(table: np.ndarray, error: np.ndarray, gain) -> np.ndarray:
    """The seed's eq. 17: u_{k+1} = u_k + Γ e_k with Γ diagonal over (x, y, z, yaw)."""
    table, error = _check(table, error)
    return _start_at_first_row(table[1:] + error * np.asarray(gain, dtype=float))


def shift_rows(signal: np.ndarray, lead: int) -> np.ndarray:
    """signal(j + lead), holding the last row past the end."""
    if lead <= 0:
        return signal.copy()
    shifted = np.empty_like(signal)
    shifted[:-lead] = signal[lead:]
    shifted[-lead:] = signal[-1]
    return shifted


def zero_phase_lowpass(signal: np.ndarray, bandwidth: float) -> np.ndarray:
    """Forward-backward first-order low-pass along the rows (no phase shift, -6 dB at `bandwidth`).

    `bandwidth` is in cycles per row; 0.5 (Nyquist) or more returns the signal unchanged."""
    if bandwidth >= 0.5:
        return signal.copy()
    if bandwidth <= 0:
        raise LawError(f"q_bandwidth must be > 0 cycles per row, got {bandwidth}")
    # One pass of y = a y + (1 - a) x has |H| = 1/sqrt(2) at omega_c; two passes give 1/2 there.
    omega = 2 * np.pi * bandwidth
    a = 2 - np.cos(omega) - np.sqrt((2 - np.cos(omega)) ** 2 - 1)
    out = np.array(signal, dtype=float)
    for direction in (1, -1):
        rows = range(len(out)) if direction == 1 else range(len(out) - 1, -1, -1)
        state = None
        for j in rows:
            state = out[j] if state is None else a * state + (1 - a) * out[j]
            out[j] = state
    return out


def p_type_filtered(table: np.ndarray, error: np.ndarray, gain, reference: np.ndarray, lead: int = 0,
                    q_bandwidth: float = 0.5) -> np.ndarray:
    """u_{k+1} = r + Q[(u_k - r) + Γ e_k(· + lead)]."""
    table, error = _check(table, error)
    if lead < 0 or lead >= len(error):
        raise LawError(f"lead must be 0..{len(error) - 1} rows, got {lead}")
    correction = (table[1:] - reference) + shift_rows(error, lead) * np.asarray(gain, dtype=float)
    return _start_at_first_row(reference + zero_phase_lowpass(correction, q_bandwidth))


def lifted(markov: np.ndarray, n: int) -> np.ndarray:
    """The n x (n + 1) map G from a table (start, then n timed rows) to the positions sampled at
    the ends of the timed rows, y = G u, for a flight that hovers still at the start first.

    Column i >= 1 (timed row i - 1) acts from its own row on through the Markov parameters h
    (lower-triangular Toeplitz). The start has acted since long before, so its column holds what is
    left of the step response, G[j, 0] = h[j+1] + h[j+2] + ...: a table moved as a whole moves
    every sample by the static gain."""
    full = np.zeros((n + 1, n + 1))
    for i, h in enumerate(markov[:n + 1]):
        full += np.diag(np.full(n + 1 - i, h), -i)
    remainder = np.cumsum(markov[::-1])[::-1]
    full[:, 0] = 0.0
    full[: min(n + 1, len(markov)), 0] = remainder[:n + 1]
    return full[1:]


def identify_markov(inputs: list[np.ndarray], outputs: list[np.ndarray], memory: int,
                    ridge: float = 1e-6) -> np.ndarray:
    """Markov parameters h[0..memory-1] of one axis from flights (u_k with its start, y_k), by least
    squares on the differences to the first flight: y_k - y_0 = G(h) (u_k - u_0)."""
    if len(inputs) < 2:
        raise LawError("identifying a model needs at least two flights with different tables")
    return fit_markov([(u - inputs[0], y - outputs[0]) for u, y in zip(inputs[1:], outputs[1:])], memory, ridge)


def fit_markov(differences: list[tuple[np.ndarray, np.ndarray]], memory: int, ridge: float = 1e-6) -> np.ndarray:
    """Least-squares Markov parameters from (Δu, Δy) pairs with Δy = G(h) Δu (G as `lifted`)."""
    rows, targets = [], []
    for du, dy in differences:
        n = len(du)
        # Column i: Δu delayed by i rows, the start's Δu[0] standing since before the stream; the
        # sample of the start itself is not taken (row 0).
        regressor = np.column_stack([du[np.clip(np.arange(n) - i, 0, None)] for i in range(memory)])
        rows.append(regressor[1:])
        targets.append(dy)
    a = np.vstack(rows)
    b = np.concatenate(targets)
    energy = float(np.sum(a * a))
    if energy < 1e-12:
        raise LawError("the flights so far have identical tables: nothing to identify a model from")
    return np.linalg.solve(a.T @ a + ridge * energy * np.eye(memory), a.T @ b)


def norm_optimal_step(error: np.ndarray, g: np.ndarray, weight: float) -> np.ndarray:
    """Δu minimising ||e - G Δu||² + w ||Δu||² for one axis (least norm where G is singular)."""
    columns = g.shape[1]
    return np.linalg.lstsq(g.T @ g + weight * np.eye(columns), g.T @ error, rcond=None)[0]


def norm_optimal(tables: list[np.ndarray], positions: list[np.ndarray], error: np.ndarray, gain,
                 reference: np.ndarray, weight: float = 0.05, memory: int = 10, lead: int = 1,
                 q_bandwidth: float = 0.5, shared_xy: bool = True) -> tuple[np.ndarray, dict]:
    """The next table from all flights so far: tables[k] (N + 1, 4) flown, positions[k] its (N, 3) samples.

    Learns the axes whose gain is non-zero; the gain itself is the first step's (no model yet).
    Returns (u_{k+1}, information about the model used)."""
    table, error = _check(tables[-1], error)
    gain = np.asarray(gain, dtype=float)
    if len(tables) < 2:
        first = p_type_filtered(table, error, gain, reference, lead=lead, q_bandwidth=q_bandwidth)
        return first, {"model": "none yet: first step is p-type-filtered with the mission's gain"}
    n = len(error)
    memory = int(min(memory, n))
    new = table.copy()
    info: dict = {"model": "identified", "markov": {}}
    learned = [axis for axis in range(3) if gain[axis] > 0]

    def differences(axes):
        return [(t[:, a] - tables[0][:, a], p[:, a] - positions[0][:, a])
                for a in axes for t, p in zip(tables[1:], positions[1:])]

    # x and y are flown by the same loop gains: one model from both has twice the data, and from two
    # or three flights separate models come out noisier than the axes really differ.
    shared = fit_markov(differences([a for a in learned if a < 2]), memory) if shared_xy and 0 in learned \
        and 1 in learned else None
    for axis in learned:
        h = shared if shared is not None and axis < 2 else fit_markov(differences([axis]), memory)
        info["markov"][AXES[axis]] = [round(float(v), 5) for v in h]
        g = lifted(h, n)
        new[:, axis] += norm_optimal_step(error[:, axis], g, weight * float(np.sum(h * h)))
    return new, info


LAWS = ("p-type", "p-type-filtered", "norm-optimal")
OPTIONS = {
    "p-type": {},
    "p-type-filtered": {"lead": (int, 0, 0, 50), "q_bandwidth": (float, 0.5, 0.01, 0.5)},
    "norm-optimal": {"weight": (float, 0.05, 0.0, 100.0), "memory": (int, 10, 1, 200), "lead": (int, 1, 0, 50),
                     "q_bandwidth": (float, 0.5, 0.01, 0.5), "shared_xy": (bool, True, False, True)},
}


def resolve_options(law: str, options: dict | None) -> dict:
    """The law's options with defaults filled in; LawError naming an unknown or out-of-range one."""
    if law not in OPTIONS:
        raise LawError(f"unknown learning law {law!r}; choose one of {', '.join(LAWS)}")
    spec = OPTIONS[law]
    given = dict(options or {})
    unknown = sorted(set(given) - set(spec))
    if unknown:
        raise LawError(f"law {law} has no option {unknown[0]!r} (it takes: {', '.join(spec) or 'none'})")
    resolved = {}
    for name, (kind, default, low, high) in spec.items():
        value = given.get(name, default)
        if kind is bool:
            if not isinstance(value, bool):
                raise LawError(f"law {law} option {name}: expected true or false, got {value!r}")
            resolved[name] = value
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isfinite(value):
            raise LawError(f"law {law} option {name}: expected a finite number, got {value!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and value != int(value)):
            raise LawError(f"law {law} option {name}: expected {'a whole number' if kind is int else 'a number'}, "
                           f"got {value!r}")
        if not low <= value <= high:
            raise LawError(f"law {law} option {name}={value} is outside {low}..{high}")
        resolved[name] = kind(value)
    return resolved


def next_table(law: str, tables: list[np.ndarray], positions: list[np.ndarray], errors: list[np.ndarray], gain,
               reference: np.ndarray, options: dict | None = None) -> tuple[np.ndarray, dict]:
    """u_{k+1} by the mission's law from every flight so far (tables, sampled positions, errors)."""
    opts = resolve_options(law, options)
    if law == "p-type":
        return p_type(tables[-1], errors[-1], gain), {}
    if law == "p-type-filtered":
        return p_type_filtered(tables[-1], errors[-1], gain, reference, **opts), {}
    return norm_optimal(tables, positions, errors[-1], gain, reference, **opts)
