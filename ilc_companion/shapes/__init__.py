"""Reference shapes: a generator of rows (x, y, z, yaw in rad, mission frame) from sample times, and
its parameters, each declared once as a Setting (ilc_companion/settings.py: kind, default, unit,
help, bounds). A mission names one in `reference.generator` and sets its parameters in
`reference.parameters`; the mission reader checks each against its declaration before the shape
is called.

Adding a shape: one file, say ilc_companion/shapes/spiral.py,

    import numpy as np

    from . import CENTER, HEIGHT, Setting, shape


    @shape("spiral", Setting("radius", "positive", 1.0, "m", "radius of the last turn"),
           Setting("omega", "nonzero", 0.3, "rad/s", "turn rate; negative turns clockwise"),
           Setting("turns", "positive", 3.0, "", "turns from the centre out", high=20.0),
           HEIGHT, CENTER)
    def spiral(t, p):
        # the radius grows linearly to `radius` over the turns
        r = p["radius"] * np.clip(p["omega"] * t / (2 * np.pi * p["turns"]), 0.0, 1.0)
        x = p["center"][0] + r * np.cos(p["omega"] * t)
        y = p["center"][1] + r * np.sin(p["omega"] * t)
        return np.c_[x, y, np.full_like(t, p["z"]), np.zeros_like(t)]

and one line at the end of this file: `from .spiral import spiral`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..settings import Setting


@dataclass(frozen=True)
class Shape:
    name: str
    rows: Callable[[np.ndarray, dict], np.ndarray]  # (sample times, parameters) -> (N, 4) rows
    parameters: tuple[Setting, ...]
    help: str  # one line: what it flies


# Parameters several shapes share.
HEIGHT = Setting("z", "number", None, "m", "height of the path (ENU up; NED: negative)")
YAW = Setting("yaw_deg", "number", 0.0, "deg", "heading held along the path")
CENTER = Setting("center", "pair", (0.0, 0.0), "m", "x, y of the path's middle")

SHAPES: dict[str, Shape] = {}  # by name, in the order registered


def shape(name: str, *parameters: Setting):
    """Decorator: register the generator as the shape `name`, with its parameters."""
    def register(rows: Callable[[np.ndarray, dict], np.ndarray]):
        SHAPES[name] = Shape(name, rows, parameters, (rows.__doc__ or "").strip().splitlines()[0])
        return rows
    return register


# The shapes, each registering itself; they use the declarations above, so they come after them.
from .lemniscate import lemniscate  # noqa: E402
from .circle import circle  # noqa: E402
from .rectangle import rectangle  # noqa: E402
from .figure_eight_3d import figure_eight_3d  # noqa: E402

__all__ = ["CENTER", "HEIGHT", "SHAPES", "YAW", "Setting", "Shape", "circle", "figure_eight_3d", "lemniscate",
           "rectangle", "shape"]
