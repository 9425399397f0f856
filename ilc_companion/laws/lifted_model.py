"""The lifted model of a flight, y = G u, and its identification from the flights already flown:
Markov parameters by least squares, and the path model's springs κ (norm-optimal's maths).

What a step holds grows with the rows, never with the flights: every least-squares problem is
formed as its normal equations summed flight by flight, so a step holds a few (N + 1) x (N + 1)
matrices (`DENSE_MATRICES`, norm_optimal.py states the step's memory from it) however many flights
the run has flown."""

from __future__ import annotations

import numpy as np

from . import LawError

# What norm-optimal's step holds at its peak, learning x, y and z with the path model and yaw: the
# lifted maps of the axes and the step's normal equations and their factorisations (measured: about
# 9; tests/test_laws.py measures the step against the memory stated from these), ...
DENSE_MATRICES = 12  # (N + 1) x (N + 1) matrices
FLIGHT_VECTORS = 8  # ... and vectors of the rows per flight and axis (its Δu, Δy, M Δy, ...)


def lifted(markov: np.ndarray, n: int) -> np.ndarray:
    """The (n + 1) x (n + 1) map G from a table (start, then n timed rows) to its samples (the end
    of the hover, then the end of each row), y = G u, for a flight that hovers still at the start.

    Column i >= 1 (timed row i - 1) acts from its own row on through the Markov parameters h
    (lower-triangular Toeplitz). The start has acted since long before, so its column holds what is
    left of the step response, G[j, 0] = h[j] + h[j+1] + ...: a table moved as a whole moves every
    sample by the static gain."""
    g = np.zeros((n + 1, n + 1))
    for i, h in enumerate(markov[:n + 1]):
        rows = np.arange(i, n + 1)
        g[rows, rows - i] = h  # the i-th diagonal below the main one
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
    normal, right = np.zeros((memory, memory)), np.zeros(memory)
    for du, dy in differences:  # the stacked problem's normal equations, one pair at a time
        a = _delayed(du, memory)
        normal += a.T @ a
        right += a.T @ dy
    energy = float(np.trace(normal))  # the sum of the squares of the stacked matrix
    if energy < 1e-12:
        raise LawError("the flights so far have identical tables: nothing to identify a model from")
    return np.linalg.solve(normal + ridge * energy * np.eye(memory), right)


def where_flown(n: int) -> np.ndarray:
    """M, with (M y)(i) where table row i was flown: the hover sample for the start, the mean of
    the row's two ends for a timed row."""
    m = np.zeros((n + 1, n + 1))
    m[0, 0] = 1.0
    rows = np.arange(1, n + 1)
    m[rows, rows] = m[rows, rows - 1] = 0.5
    return m


def flown_at(samples: np.ndarray) -> np.ndarray:
    """M y (M as `where_flown`) without the matrix."""
    out = np.array(samples, dtype=float)
    out[1:] = 0.5 * samples[1:] + 0.5 * samples[:-1]
    return out


def path_operator(g: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """I + G diag(κ) M (M as `where_flown`), the path model's Δy = G (Δu - κ ∘ M Δy) solved for Δy,
    without M as a matrix: M's columns are 1 (the start) and the halves of two neighbouring rows."""
    scaled = g * kappa[None, :]  # G diag(κ)
    out = 0.5 * scaled
    out[:, :-1] += 0.5 * scaled[:, 1:]  # column j of G diag(κ) M: halves of columns j and j + 1 ...
    out[:, 0] = scaled[:, 0] + 0.5 * scaled[:, 1] if len(kappa) > 1 else scaled[:, 0]  # ... the start's whole
    del scaled
    out[np.diag_indices_from(out)] += 1.0
    return out


def second_difference_penalty(size: int, smallness: float, roughness: float) -> np.ndarray:
    """smallness I + roughness DᵀD, D the second difference along `size` rows, built by its bands."""
    out = np.zeros((size, size))
    rows = np.arange(max(size - 2, 0))
    stencil = (1.0, -2.0, 1.0)
    for a, da in enumerate(stencil):
        for b, db in enumerate(stencil):
            out[rows + a, rows + b] += da * db
    out *= roughness
    out[np.diag_indices(size)] += smallness
    return out


PATH_ROUNDS = 10  # alternating least-squares rounds of the path model
PATH_SIZE, PATH_ROUGHNESS = 1e-3, 0.1  # penalties on κ and on its second difference along the rows


def fit_path_model(differences: dict[int, list[tuple[np.ndarray, np.ndarray]]], memory: int,
                   ridge: float = 1e-6) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Markov parameters shared by the axes given, and each axis's spring κ along the table, from
    (Δu, Δy) pairs per axis with Δy = G(h) (Δu - κ ∘ M Δy)."""
    n = len(next(iter(differences.values()))[0][0]) - 1
    penalty = second_difference_penalty(n + 1, PATH_SIZE, PATH_ROUGHNESS)
    kappa = {axis: np.zeros(n + 1) for axis in differences}
    h = np.zeros(memory)
    for _ in range(PATH_ROUNDS):
        # h given κ: the loop sees the table less what the spring pulls back.
        h = fit_markov([(du - kappa[axis] * flown_at(dy), dy) for axis, pairs in differences.items()
                        for du, dy in pairs], memory, ridge)
        g = lifted(h, n)
        gram = g.T @ g
        for axis, pairs in differences.items():  # κ given h: Δy - G Δu = -G diag(M Δy) κ, stacked over pairs
            # With A_p = -G diag(v_p), v_p = M Δy_p: Σ A_pᵀ A_p = GᵀG ∘ Σ v_p v_pᵀ, Σ A_pᵀ b_p = -Σ v_p ∘ Gᵀ b_p.
            flown = np.column_stack([flown_at(dy) for _, dy in pairs])
            normal = flown @ flown.T
            normal *= gram
            right = -sum(v * (g.T @ (dy - g @ du)) for v, (du, dy) in zip(flown.T, pairs))
            scale = float(np.diag(gram) @ np.sum(flown * flown, axis=1)) / (n + 1)  # Σ |A_p|² / (n + 1)
            normal += scale * penalty
            kappa[axis] = np.linalg.solve(normal, right)
            del normal
        del gram
    return h, kappa


def explained(differences: dict[int, list[tuple[np.ndarray, np.ndarray]]], g: np.ndarray, kappa: dict,
              n: int) -> float:
    """1 - |Δy - predicted|² / |Δy|² over the axes and the pairs of flights the model came from: how
    much of what the flights did differently it predicts from their tables. Near the floor a single
    pair is mostly noise; the large early steps say whether the model is the loop's."""
    residual = total = 0.0
    for a, pairs in differences.items():
        changes = np.column_stack([du for du, _ in pairs])
        flown = np.column_stack([dy for _, dy in pairs])
        predicted = g @ changes
        if a in kappa:  # Δy = G(Δu - κ∘MΔy)  <=>  (I + G diag(κ) M) Δy = G Δu
            predicted = np.linalg.solve(path_operator(g, kappa[a]), predicted)
        residual += float(np.sum((flown - predicted) ** 2))
        total += float(np.sum(flown ** 2))
    return 1.0 - residual / total if total > 0 else 0.0


def norm_optimal_step(error: np.ndarray, g: np.ndarray, weight: float) -> np.ndarray:
    """Δu minimising ||e - G Δu||² + w ||Δu||² for one axis (least norm where G is singular)."""
    normal = g.T @ g
    normal[np.diag_indices_from(normal)] += weight
    return np.linalg.lstsq(normal, g.T @ error, rcond=None)[0]
