"""p-type-filtered: u_{k+1} = r + Q[(u_k - r) + Γ e_k(· + d)], a time shift and a zero-phase Q filter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import Law, LawOptionError, check_shapes, initial_table, option, register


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
        raise LawOptionError(f"q_bandwidth must be above 0 cycles per row, got {bandwidth}")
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


def p_type_filtered(table: np.ndarray, error: np.ndarray, gain, reference: np.ndarray, *, lead: int,
                    q_bandwidth: float) -> np.ndarray:
    """u_{k+1} = r + Q[(u_k - r) + Γ e_k(· + lead)]."""
    table, error = check_shapes(table, error)
    if lead < 0 or lead >= len(error):
        raise LawOptionError(f"lead must be 0..{len(error) - 1} rows, got {lead}")
    correction = (table[1:] - reference) + shift_rows(error, lead) * np.asarray(gain, dtype=float)
    return initial_table(reference + zero_phase_lowpass(correction, q_bandwidth))


@register
@dataclass(frozen=True)
class PTypeFiltered(Law):
    """u_{k+1} = r + Q[(u_k - r) + Γ e_k(· + d)], the start following timed row 0.
    `lead` d shifts the error d rows earlier (the row that caused an error is the one before it when
    the loop lags); `q_bandwidth` (cycles per row, 0 < b <= 0.5) low-passes the learned correction
    forwards and backwards, so no phase is added and noise above b is not learned. Use it at fast
    waypoint rates, where plain P-type learns the lag and noise along with the disturbance.
    Tuned on the seed's lemniscate in the bundled SITL's `lab` room (benchmarks/reproduce_seed.py)."""

    name = "p-type-filtered"
    default_gain = (0.8, 0.8, 0.0, 0.0)

    lead: int = option(0, 0, 50, "rows", "shift of the error to earlier rows (the loop's lag)")
    q_bandwidth: float = option(0.3, 0.01, 0.5, "cycles/row", "zero-phase low-pass of the correction; 0.5 passes all")

    def learn(self, tables, positions, errors, gain, reference):
        return p_type_filtered(tables[-1], errors[-1], gain, reference, lead=self.lead,
                               q_bandwidth=self.q_bandwidth), {}
