"""p-type, the seed's eq. 17: u_{k+1}(j) = u_k(j) + Γ e_k(j), exactly as published."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import Law, check_shapes, initial_table, register


def p_type(table: np.ndarray, error: np.ndarray, gain) -> np.ndarray:
    """The seed's eq. 17: u_{k+1} = u_k + Γ e_k with Γ diagonal over (x, y, z, yaw)."""
    table, error = check_shapes(table, error)
    return initial_table(table[1:] + error * np.asarray(gain, dtype=float))


@register
@dataclass(frozen=True)
class PType(Law):
    """u_{k+1}(j) = u_k(j) + Γ e_k(j), and the start follows timed row 0 (the seed's drone waits at
    its first waypoint). No model, no options. Converges on an axis when |1 - Γ g_0| < 1 for the
    loop's immediate response g_0 to a held row, and only while the later Markov parameters stay
    small against g_0, which slow waypoint rates give. The seed's Γ = diag(0.2, 0.2, 0, 0) is
    cautious: it removes about a fifth of the repeatable error per flight."""

    name = "p-type"
    default_gain = (0.2, 0.2, 0.0, 0.0)  # the seed's eq. 18

    def learn(self, tables, positions, errors, gain, reference):
        return p_type(tables[-1], errors[-1], gain), {}
