"""What one learning step really holds: run in a process of its own (`python tests/step_memory.py
LAW ROWS FLIGHTS [OPTIONS_JSON]`), it builds a history of FLIGHTS flights of a loop with a lag and
an offset on x, y, z and yaw, then takes one step learning all four, and prints as JSON the seconds it
took and the resident memory it added at its peak (VmHWM reset just before it, so LAPACK's work
space, which numpy takes with malloc, counts too)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def history(rows: int, flights: int, seed: int = 0):
    """Tables, positions, errors and the reference of `flights` flights of a slow lemniscate."""
    from ilc_companion import laws

    rng = np.random.default_rng(seed)
    t = np.arange(rows) * 0.02
    reference = np.c_[np.sin(0.3 * t), np.sin(0.3 * t) * np.cos(0.3 * t), np.ones(rows), np.zeros(rows)]
    response = 0.6 * 0.5 ** np.arange(8)  # a held row's effect on the following samples
    tables, positions, errors = [], [], []
    u = laws.initial_table(reference)
    for _ in range(flights):
        y = np.column_stack([np.convolve(u[:, a], response)[:rows + 1] + 0.05 for a in range(4)])
        y += rng.normal(0, 0.01, y.shape)
        tables.append(u.copy())
        positions.append(y)
        errors.append(reference - y[1:])
        u = u + np.r_[np.zeros((1, 4)), 0.5 * errors[-1]] + rng.normal(0, 1e-3, u.shape)
    return tables, positions, errors, reference


def measure(law: str, rows: int, flights: int, options: dict | None = None) -> dict:
    """{'seconds', 'added' (bytes), 'stated' (bytes)} of one step, measured in a fresh process."""
    done = subprocess.run([sys.executable, str(Path(__file__)), law, str(rows), str(flights),
                           json.dumps(options or {})], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True)
    return json.loads(done.stdout)


def _status(key: str) -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith(key))


def main(law_name: str, rows: int, flights: int, options: dict) -> None:
    from ilc_companion import laws

    law = laws.create(law_name, options)
    tables, positions, errors, reference = history(rows, flights)
    with open("/proc/self/clear_refs", "w") as clear:
        clear.write("5")  # the peak resident size starts again from what the process holds now
    before = _status("VmRSS:")
    started = time.perf_counter()
    law.next_table(tables, positions, errors, (0.8, 0.8, 0.8, 0.8), reference)
    seconds = time.perf_counter() - started
    print(json.dumps({"seconds": seconds, "added": _status("VmHWM:") - before,
                      "stated": law.step_memory(rows) if hasattr(law, "step_memory") else None}))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), json.loads(sys.argv[4]) if len(sys.argv) > 4 else {})
