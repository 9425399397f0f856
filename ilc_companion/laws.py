"""Iterative Learning Control laws: pure numpy, arrays in and arrays out, no I/O.

A table u is N + 1 rows over (x, y, z, yaw) in the mission frame: row 0 is the start, the point the
vehicle hovers still at before the stream, and rows 1..N are the timed rows. The reference r is the
N timed rows; the first table is u_0 = [r(0); r] (`initial_table`). A flight's positions y are
N + 1 samples too: y(0) at the end of the hover, y(j + 1) at the end of timed row j's hold. An error
e_k is (N, 4): e_k(j) = r(j) - y(j + 1).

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
    Δu = argmin ||ê_k - G Δu||² + w ||Δu||²  =  (GᵀG + w I)⁻¹ Gᵀ ê_k,   u_{k+1} = u_k + Δu
    G is the lifted map from a table to the samples, one per learned axis, built from `memory`
    Markov parameters identified by least squares from the differences between consecutive flights
    (Δy = G Δu: the repeating disturbance cancels). The start has acted since long before the
    stream, so its column is the step response's remainder; each timed row acts from its own row on
    (lower-triangular Toeplitz). The start is learned as a row of its own: tied to timed row 0, G is
    square and, at fast waypoint rates, nearly singular (the loop's sampling zero, near -1.4 at 1
    waypoint/s, leaves an alternating error at the first rows that no bounded table removes).
    Until two flights exist there is no model: the first step is p-type-filtered with the
    mission's gain, whose non-zero entries also choose the axes learned.
    `path_gain` (default false) adds what a disturbance that depends on position does: moving the
    path moves the disturbance felt, which acts like a spring along the path,
        Δy = G (Δu - κ ∘ m(Δy)),   m(Δy)(i) = where table row i was flown (the mean of its two ends),
    with one κ per table row and axis, identified with the Markov parameters (alternating least
    squares, κ kept small and smooth along the rows), so the step uses (I + G diag(κ) M)⁻¹ G.
    In the bundled SITL's `lab` room the loop's static gain varies along the lemniscate (a local
    model from many flights around one table showed it), and a model without it mispredicts the
    first learned steps.
    `average` (default 1) is how many of the latest flights (the first, far-off one never) estimate
    the error the current table would give: ê_k = Σ 2^-(k-j) (e_j - G (u_k - u_j)) / Σ 2^-(k-j),
    which halves the noise one flight passes on to the next table.
    `weight` w trades speed against noise: 0 inverts the model (fastest, feeds each flight's
    non-repeatable noise straight into the next table), larger values learn less per flight.
    `shared_xy` (default true) fits one set of Markov parameters to x and y together: they are flown
    by the same loop gains, and from two or three flights separate models come out noisier than the
    axes really differ.
    Use it when the error must reach the noise floor in a few flights.
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("x", "y", "z", "yaw")


class LawError(ValueError):
    pass


def initial_table(reference: np.ndarray) -> np.ndarray:
    """Timed rows with their start at the first of them: u_0 from the reference, and the tables
    of the laws that keep the start at row 0."""
    reference = np.asarray(reference, dtype=float)
    return np.r_[reference[:1], reference]


def _check(table: np.ndarray, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    table = np.asarray(table, dtype=float)
    error = np.asarray(error, dtype=float)
    if table.ndim != 2 or error.ndim != 2 or table.shape[1] != 4 or table.shape != (len(error) + 1, 4):
        raise LawError(f"table {table.shape} must be (N + 1, 4): the start and the rows of error {error.shape}")
    return table, error


def p_type(table: np.ndarray, error: np.ndarray, gain) -> np.ndarray:
    """The seed's eq. 17: u_{k+1} = u_k + Γ e_k with Γ diagonal over (x, y, z, yaw)."""
    table, error = _check(table, error)
    return initial_table(table[1:] + error * np.asarray(gain, dtype=float))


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
    return initial_table(reference + zero_phase_lowpass(correction, q_bandwidth))


def lifted(markov: np.ndarray, n: int) -> np.ndarray:
    """The (n + 1) x (n + 1) map G from a table (start, then n timed rows) to its samples (the end
    of the hover, then the end of each row), y = G u, for a flight that hovers still at the start.

    Column i >= 1 (timed row i - 1) acts from its own row on through the Markov parameters h
    (lower-triangular Toeplitz). The start has acted since long before, so its column holds what is
    left of the step response, G[j, 0] = h[j] + h[j+1] + ...: a table moved as a whole moves every
    sample by the static gain."""
    g = np.zeros((n + 1, n + 1))
    for i, h in enumerate(markov[:n + 1]):
        g += np.diag(np.full(n + 1 - i, h), -i)
    remainder = np.cumsum(markov[::-1])[::-1]
    g[:, 0] = 0.0
    g[: min(n + 1, len(markov)), 0] = remainder[:n + 1]
    return g


def _delayed(signal: np.ndarray, memory: int) -> np.ndarray:
    """Column i: the signal i rows earlier, its row 0 (the start) standing since before the stream."""
    n = len(signal)
    return np.column_stack([signal[np.clip(np.arange(n) - i, 0, None)] for i in range(memory)])


def consecutive_differences(inputs, outputs) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Δu, Δy) between each flight and the one before it, for one axis."""
    return [(inputs[k] - inputs[k - 1], outputs[k] - outputs[k - 1]) for k in range(1, len(inputs))]


def fit_markov(differences: list[tuple[np.ndarray, np.ndarray]], memory: int, ridge: float = 1e-6) -> np.ndarray:
    """Least-squares Markov parameters from (Δu, Δy) pairs with Δy = G(h) Δu (G as `lifted`)."""
    a = np.vstack([_delayed(du, memory) for du, _ in differences])
    b = np.concatenate([dy for _, dy in differences])
    energy = float(np.sum(a * a))
    if energy < 1e-12:
        raise LawError("the flights so far have identical tables: nothing to identify a model from")
    return np.linalg.solve(a.T @ a + ridge * energy * np.eye(memory), a.T @ b)


def where_flown(n: int) -> np.ndarray:
    """M, with (M y)(i) where table row i was flown: the hover sample for the start, the mean of
    the row's two ends for a timed row."""
    m = np.zeros((n + 1, n + 1))
    m[0, 0] = 1.0
    rows = np.arange(1, n + 1)
    m[rows, rows] = m[rows, rows - 1] = 0.5
    return m


PATH_ROUNDS = 10  # alternating least-squares rounds of the path model
PATH_SIZE, PATH_ROUGHNESS = 1e-3, 0.1  # penalties on κ and on its second difference along the rows


def fit_path_model(differences: dict[int, list[tuple[np.ndarray, np.ndarray]]], memory: int,
                   ridge: float = 1e-6) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Markov parameters shared by the axes given, and each axis's spring κ along the table, from
    (Δu, Δy) pairs per axis with Δy = G(h) (Δu - κ ∘ M Δy)."""
    n = len(next(iter(differences.values()))[0][0]) - 1
    m = where_flown(n)
    second = np.diff(np.eye(n + 1), 2, axis=0)
    penalty = PATH_SIZE * np.eye(n + 1) + PATH_ROUGHNESS * second.T @ second
    kappa = {axis: np.zeros(n + 1) for axis in differences}
    h = np.zeros(memory)
    for _ in range(PATH_ROUNDS):
        # h given κ: the loop sees the table less what the spring pulls back.
        h = fit_markov([(du - kappa[axis] * (m @ dy), dy) for axis, pairs in differences.items()
                        for du, dy in pairs], memory, ridge)
        g = lifted(h, n)
        for axis, pairs in differences.items():  # κ given h: Δy - G Δu = -G diag(M Δy) κ
            a = np.vstack([-g * (m @ dy)[None, :] for _, dy in pairs])
            b = np.concatenate([dy - g @ du for du, dy in pairs])
            scale = float(np.sum(a * a)) / (n + 1)
            kappa[axis] = np.linalg.solve(a.T @ a + scale * penalty, a.T @ b)
    return h, kappa


PATH_GAIN_RANGE = (0.25, 4.0)  # the loop's static gain along the path a path model may claim
MODEL_MIN_EXPLAINED = 0.5  # share of the flights' changes (Δy) the model must predict from Δu


def _explained(differences: dict[int, list[tuple[np.ndarray, np.ndarray]]], g: np.ndarray, kappa: dict,
               n: int) -> float:
    """1 - |Δy - predicted|² / |Δy|² over the axes and the pairs of flights the model came from: how
    much of what the flights did differently it predicts from their tables. Near the floor a single
    pair is mostly noise; the large early steps say whether the model is the loop's."""
    m = where_flown(n)
    residual = total = 0.0
    for a, pairs in differences.items():
        for du, dy in pairs:
            if a in kappa:  # Δy = G(Δu - κ∘MΔy)  <=>  (I + G diag(κ) M) Δy = G Δu
                predicted = np.linalg.solve(np.eye(n + 1) + g @ (kappa[a][:, None] * m), g @ du)
            else:
                predicted = g @ du
            residual += float(np.sum((dy - predicted) ** 2))
            total += float(np.sum(dy ** 2))
    return 1.0 - residual / total if total > 0 else 0.0


def norm_optimal_step(error: np.ndarray, g: np.ndarray, weight: float) -> np.ndarray:
    """Δu minimising ||e - G Δu||² + w ||Δu||² for one axis (least norm where G is singular)."""
    columns = g.shape[1]
    return np.linalg.lstsq(g.T @ g + weight * np.eye(columns), g.T @ error, rcond=None)[0]


def norm_optimal(tables: list[np.ndarray], positions: list[np.ndarray], errors: list[np.ndarray], gain,
                 reference: np.ndarray, weight: float = 0.05, memory: int = 10, lead: int = 1,
                 q_bandwidth: float = 0.5, shared_xy: bool = True, path_gain: bool = False,
                 average: int = 1) -> tuple[np.ndarray, dict]:
    """The next table from all flights so far: tables[k] and positions[k] (N + 1 rows each, the
    start first), errors[k] (N rows).

    Learns the axes whose gain is non-zero; the gain itself is the first step's (no model yet).
    Returns (u_{k+1}, information about the model used)."""
    table, error = _check(tables[-1], errors[-1])
    gain = np.asarray(gain, dtype=float)
    if len(tables) < 2:
        first = p_type_filtered(table, error, gain, reference, lead=lead, q_bandwidth=q_bandwidth)
        return first, {"model": "none yet: first step is p-type-filtered with the mission's gain"}
    n = len(error)
    memory = int(min(memory, n))
    k = len(tables) - 1
    new = table.copy()
    info: dict = {"model": "identified" + (" with path gain" if path_gain else ""), "markov": {}}
    learned = [axis for axis in range(3) if gain[axis] > 0]
    # x and y are flown by the same loop gains: one model from both has twice the data.
    groups = [[a for a in learned if a < 2]] + [[a] for a in learned if a == 2] if shared_xy \
        else [[a] for a in learned]
    maps = {}
    for axes in [group for group in groups if group]:
        differences = {a: consecutive_differences([t[:, a] for t in tables], [p[:, a] for p in positions]) for a in axes}
        h, kappa = fit_markov([pair for pairs in differences.values() for pair in pairs], memory), {}
        if path_gain:
            h_path, kappa_path = fit_path_model(differences, memory)
            gains = [1.0 / np.maximum(1.0 + kappa_path[a], 1e-3) for a in axes]
            low, high = min(float(g.min()) for g in gains), max(float(g.max()) for g in gains)
            if PATH_GAIN_RANGE[0] <= low and high <= PATH_GAIN_RANGE[1]:
                h, kappa = h_path, kappa_path
            else:  # a spring that halves or doubles the loop's gain is noise fitted, not the room
                info.setdefault("rejected", []).append(
                    f"path gain {low:.3g}..{high:.3g} of {'/'.join(AXES[a] for a in axes)} is outside "
                    f"{PATH_GAIN_RANGE[0]}..{PATH_GAIN_RANGE[1]}: plain model used")
        g = lifted(h, n)
        explained = _explained(differences, g, kappa, n)
        info.setdefault("explained", {})["/".join(AXES[a] for a in axes)] = round(explained, 3)
        if explained < MODEL_MIN_EXPLAINED:
            # The model does not predict what the last flight did differently: its step would follow
            # noise. The safe step is the filtered P-type one, for these axes.
            info.setdefault("rejected", []).append(
                f"model of {'/'.join(AXES[a] for a in axes)} explains {explained:.0%} of the flights' changes "
                f"(needs {MODEL_MIN_EXPLAINED:.0%}): p-type-filtered step used")
            fallback = p_type_filtered(table, error, gain, reference, lead=lead, q_bandwidth=q_bandwidth)
            for a in axes:
                new[:, a] = fallback[:, a]
            continue
        for a in axes:
            info["markov"][AXES[a]] = [round(float(v), 5) for v in h]
            if a in kappa:
                effective = np.linalg.solve(np.eye(n + 1) + g @ (kappa[a][:, None] * where_flown(n)), g)
                gains = 1.0 / np.maximum(1.0 + kappa[a], 1e-3)  # the loop's static gain along the path
                info.setdefault("path_gain", {})[AXES[a]] = [round(float(gains.min()), 3),
                                                            round(float(gains.max()), 3)]
            else:
                effective = g
            maps[a] = (effective[1:], float(np.sum(h * h)))
    recent = range(max(1, k - average + 1), k + 1)  # flight 0 flew a table far from the current one
    weights = np.array([0.5 ** (k - j) for j in recent])
    for a, (g, energy) in maps.items():
        estimate = sum(w * (errors[j][:, a] - g @ (table[:, a] - tables[j][:, a]))
                       for w, j in zip(weights, recent)) / weights.sum()
        new[:, a] += norm_optimal_step(estimate, g, weight * energy)
    return new, info


def noise_floor_from_flights(tables: list[np.ndarray], positions: list[np.ndarray]) -> float | None:
    """An upper bound on the MSE no table can remove: half the mean square difference between the
    two consecutive flights that flew the most alike tables (rows and axes averaged like the MSE).
    What those two flights did differently is their noise plus the effect of their small change of
    table, so the bound is tight once learning has settled or where noise is all there is (a GPS-
    class vehicle, whose noise is mostly in motion and which a hover shows too calm). None before
    two flights."""
    if len(tables) < 2:
        return None
    with np.errstate(over="ignore"):  # a hand-edited table of 1e308: its pair is simply not the most alike
        pairs = [(float(np.mean((tables[k][:, :3] - tables[k - 1][:, :3]) ** 2)),
                  0.5 * float(np.mean((positions[k][:, :3] - positions[k - 1][:, :3]) ** 2)))
                 for k in range(1, len(tables))]
    return min(pairs)[1]


LAWS = ("p-type", "p-type-filtered", "norm-optimal")
OPTIONS = {
    "p-type": {},
    "p-type-filtered": {"lead": (int, 0, 0, 50), "q_bandwidth": (float, 0.5, 0.01, 0.5)},
    "norm-optimal": {"weight": (float, 0.05, 0.0, 100.0), "memory": (int, 10, 1, 200), "lead": (int, 1, 0, 50),
                     "q_bandwidth": (float, 0.5, 0.01, 0.5), "shared_xy": (bool, True, False, True),
                     "path_gain": (bool, False, False, True), "average": (int, 1, 1, 10)},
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
    try:
        with np.errstate(all="ignore"):  # what garbage history makes of it is judged by the guards
            if law == "p-type":
                return p_type(tables[-1], errors[-1], gain), {}
            if law == "p-type-filtered":
                return p_type_filtered(tables[-1], errors[-1], gain, reference, **opts), {}
            return norm_optimal(tables, positions, errors, gain, reference, **opts)
    except (np.linalg.LinAlgError, ValueError, OverflowError) as problem:  # e.g. an SVD of 1e300 rows
        raise LawError(f"the {law} law could not compute the next table from this run's flights ({problem}); "
                       f"check the run's tables for hand-edited rows") from None
