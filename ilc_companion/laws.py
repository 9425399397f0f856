"""Iterative Learning Control laws: pure numpy, arrays in and arrays out, no I/O.

Tables and errors are (N, 4) arrays over (x, y, z, yaw) in the mission's frame; row j of the error
is the reference row j minus the position reported at the end of row j's hold interval.
"""

from __future__ import annotations

import numpy as np


class LawError(ValueError):
    pass


def p_type(table: np.ndarray, error: np.ndarray, gain) -> np.ndarray:
    """The seed's eq. 17: u_{k+1}(j) = u_k(j) + Γ e_k(j), Γ diagonal over (x, y, z, yaw).

    Use it when the closed loop's response to a row is mostly immediate (slow waypoint rates); it
    needs no model, and converges monotonically for 0 < Γ < 2/|G| on each axis where G is the loop's
    steady response to a held row.
    """
    table = np.asarray(table, dtype=float)
    error = np.asarray(error, dtype=float)
    if table.shape != error.shape or table.ndim != 2 or table.shape[1] != 4:
        raise LawError(f"table {table.shape} and error {error.shape} must both be (N, 4)")
    return table + error * np.asarray(gain, dtype=float)


def update(law: str, table: np.ndarray, error: np.ndarray, gain, options: dict | None = None) -> np.ndarray:
    """The next table u_{k+1} from u_k and e_k by the mission's law."""
    if law == "p-type":
        return p_type(table, error, gain)
    raise LawError(f"learning law {law!r} is not implemented yet; use p-type")
