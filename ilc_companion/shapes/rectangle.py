import math

import numpy as np

from . import CENTER, HEIGHT, YAW, Setting, shape


@shape("rectangle", Setting("width", "positive", 2.0, "m", "side along x"),
       Setting("length", "positive", 1.0, "m", "side along y"),
       Setting("period", "positive", 20.0, "s", "time of one lap"), HEIGHT, YAW, CENTER)
def rectangle(t, p):
    """An inspection loop around a width x length box, one lap per `period` seconds, corners included."""
    w, length = p["width"], p["length"]
    cx, cy = p["center"]
    corners = np.array([[-w / 2, -length / 2], [w / 2, -length / 2], [w / 2, length / 2],
                        [-w / 2, length / 2], [-w / 2, -length / 2]]) + (cx, cy)
    edges = np.r_[0.0, np.cumsum(np.hypot(*np.diff(corners, axis=0).T))]
    s = (np.asarray(t) % p["period"]) / p["period"] * edges[-1]
    x = np.interp(s, edges, corners[:, 0])
    y = np.interp(s, edges, corners[:, 1])
    return np.c_[x, y, np.full_like(s, p["z"]), np.full_like(s, math.radians(p["yaw_deg"]))]
