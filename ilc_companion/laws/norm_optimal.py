"""norm-optimal: Δu = (GᵀG + wI)⁻¹Gᵀe_k on a lifted model G identified from the flights already flown."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import AXES, MOST_FLIGHTS, STEP_OVERHEAD, check_shapes, option, register
from .lifted_model import (DENSE_MATRICES, FLIGHT_VECTORS, consecutive_differences, explained, fit_markov,
                           fit_path_model, lifted, norm_optimal_step, path_operator)
from .p_type_filtered import PTypeFiltered

PATH_GAIN_RANGE = (0.25, 4.0)  # the loop's static gain along the path a path model may claim
MODEL_MIN_EXPLAINED = 0.5  # share of the flights' changes (Δy) the model must predict from Δu


@register
@dataclass(frozen=True)
class NormOptimal(PTypeFiltered):
    """Model identified from the flights already flown:
        Δu = argmin ||ê_k - G Δu||² + w ||Δu||²  =  (GᵀG + w I)⁻¹ Gᵀ ê_k,   u_{k+1} = u_k + Δu
    G is the lifted map from a table to the samples, one per learned axis, built from `memory`
    Markov parameters identified by least squares from the differences between consecutive flights
    (Δy = G Δu: the repeating disturbance cancels). The start has acted since long before the
    stream, so its column is the step response's remainder; each timed row acts from its own row on
    (lower-triangular Toeplitz). The start is learned as a row of its own: tied to timed row 0, G is
    square and, at fast waypoint rates, nearly singular (the loop's sampling zero, near -1.4 at 1
    waypoint/s, leaves an alternating error at the first rows that no bounded table removes).
    Until two flights exist there is no model: the first step is the p-type-filtered one (its
    `lead` and `q_bandwidth`, this law's Γ), whose non-zero entries also choose the axes learned.
    `path_gain` adds what a disturbance that depends on position does: moving the path moves the
    disturbance felt, which acts like a spring along the path,
        Δy = G (Δu - κ ∘ m(Δy)),   m(Δy)(i) = where table row i was flown (the mean of its two ends),
    with one κ per table row and axis, identified with the Markov parameters (alternating least
    squares, κ kept small and smooth along the rows), so the step uses (I + G diag(κ) M)⁻¹ G.
    In the bundled SITL's `lab` room the loop's static gain varies along the lemniscate (a local
    model from many flights around one table showed it), and a model without it mispredicts the
    first learned steps.
    `average` is how many of the latest flights (the first, far-off one never) estimate the error
    the current table would give: ê_k = Σ 2^-(k-j) (e_j - G (u_k - u_j)) / Σ 2^-(k-j), which halves
    the noise one flight passes on to the next table.
    `weight` w trades speed against noise: 0 inverts the model (fastest, feeds each flight's
    non-repeatable noise straight into the next table), larger values learn less per flight.
    `shared_xy` fits one set of Markov parameters to x and y together: they are flown by the same
    loop gains, and from two or three flights separate models come out noisier than the axes really
    differ. Use it when the error must reach the noise floor in a few flights. The defaults are
    tuned on the seed's lemniscate in the bundled SITL's `lab` room (benchmarks/reproduce_seed.py)."""

    name = "norm-optimal"
    default_gain = (0.8, 0.8, 0.0, 0.0)  # the first step's; its non-zero entries choose the axes learned
    # Its step solves and inverts dense systems of the table's rows: time grows as their cube (about
    # 5 s at 1000 rows on two cores, 20 s when three other sessions share them: the vehicle hovers).
    max_rows = 1000
    max_rows_why = "solves dense systems of the rows, whose time grows as their cube: seconds at 1000 rows"

    weight: float = option(0.01, 0.0, 100.0, "", "w, relative to the model's energy: larger learns less per flight")
    memory: int = option(8, 1, 200, "rows", "Markov parameters identified (at most the table's rows)")
    shared_xy: bool = option(True, help="one model for x and y (flown by the same loop gains)")
    path_gain: bool = option(True, help="model a disturbance that depends on where the path is flown")
    average: int = option(3, 1, 10, "flights", "latest flights the error estimate is averaged over")

    def step_memory(self, rows: int) -> int:
        """A few dense (N + 1) x (N + 1) matrices (lifted_model.DENSE_MATRICES), a few vectors of the
        rows per flight and axis (x, y, z, yaw), and the Markov fit's delayed inputs (`memory` columns of the rows)."""
        square, vector = 8 * (rows + 1) ** 2, 8 * (rows + 1)
        return (STEP_OVERHEAD + DENSE_MATRICES * square + FLIGHT_VECTORS * 4 * MOST_FLIGHTS * vector
                + 2 * min(self.memory, rows) * vector)

    def learn(self, tables, positions, errors, gain, reference):
        table, error = check_shapes(tables[-1], errors[-1])
        if len(tables) < 2:
            first, _ = super().learn(tables, positions, errors, gain, reference)
            return first, {"model": "none yet: first step is p-type-filtered with the mission's gain"}
        n = len(error)
        memory = int(min(self.memory, n))
        k = len(tables) - 1
        new = table.copy()
        info: dict = {"model": "identified" + (" with path gain" if self.path_gain else ""), "markov": {}}
        learned = [axis for axis in range(4) if gain[axis] > 0]
        yaw_measured = all(p.shape[1] > 3 and np.all(np.isfinite(p[:, 3])) for p in positions)
        if 3 in learned and not yaw_measured:
            # Flights of an earlier release recorded no yaw: nothing to identify its model from.
            learned.remove(3)
            fallback, _ = super().learn(tables, positions, errors, gain, reference)
            new[:, 3] = fallback[:, 3]
            info.setdefault("rejected", []).append("yaw was not measured in every flight: p-type-filtered step used")
        # x and y are flown by the same loop gains: one model from both has twice the data; z and
        # yaw are loops of their own.
        groups = [[a for a in learned if a < 2]] + [[a] for a in learned if a >= 2] if self.shared_xy \
            else [[a] for a in learned]
        maps = {}
        for axes in [group for group in groups if group]:
            differences = {a: consecutive_differences([t[:, a] for t in tables], [p[:, a] for p in positions])
                           for a in axes}
            h, kappa = fit_markov([pair for pairs in differences.values() for pair in pairs], memory), {}
            if self.path_gain and axes != [3]:  # a disturbance that depends on where, not on the heading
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
            share = explained(differences, g, kappa, n)
            info.setdefault("explained", {})["/".join(AXES[a] for a in axes)] = round(share, 3)
            if share < MODEL_MIN_EXPLAINED:
                # The model does not predict what the last flight did differently: its step would
                # follow noise. The safe step is the filtered P-type one, for these axes.
                info.setdefault("rejected", []).append(
                    f"model of {'/'.join(AXES[a] for a in axes)} explains {share:.0%} of the flights' changes "
                    f"(needs {MODEL_MIN_EXPLAINED:.0%}): p-type-filtered step used")
                fallback, _ = super().learn(tables, positions, errors, gain, reference)
                for a in axes:
                    new[:, a] = fallback[:, a]
                continue
            for a in axes:
                info["markov"][AXES[a]] = [round(float(v), 5) for v in h]
                if a in kappa:
                    effective = np.linalg.solve(path_operator(g, kappa[a]), g)
                    gains = 1.0 / np.maximum(1.0 + kappa[a], 1e-3)  # the loop's static gain along the path
                    info.setdefault("path_gain", {})[AXES[a]] = [round(float(gains.min()), 3),
                                                                round(float(gains.max()), 3)]
                else:
                    effective = g
                maps[a] = (effective[1:], float(np.sum(h * h)))
        recent = range(max(1, k - self.average + 1), k + 1)  # flight 0 flew a table far from the current one
        weights = np.array([0.5 ** (k - j) for j in recent])
        for a, (g, energy) in maps.items():
            estimate = sum(w * (errors[j][:, a] - g @ (table[:, a] - tables[j][:, a]))
                           for w, j in zip(weights, recent)) / weights.sum()
            new[:, a] += norm_optimal_step(estimate, g, self.weight * energy)
        return new, info
