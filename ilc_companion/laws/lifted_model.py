"""The lifted model of a flight, y = G u, and its identification from the flights already flown:
Markov parameters by least squares, and the path model's springs κ (norm-optimal's maths)."""

from __future__ import annotations

import numpy as np

from . import LawError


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


def explained(differences: dict[int, list[tuple[np.ndarray, np.ndarray]]], g: np.ndarray, kappa: dict,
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
