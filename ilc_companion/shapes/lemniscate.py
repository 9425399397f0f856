import math

import numpy as np

from . import CENTER, HEIGHT, YAW, Setting, shape


@shape("lemniscate", Setting("amplitude", "positive", 1.0, "m", "half the width along x"),
       Setting("omega", "positive", 0.3, "rad/s", "angular rate: one lap in 2π/omega s"), HEIGHT, YAW, CENTER)
def lemniscate(t, p):
    """The seed's figure-eight: x = a sin(ωt), y = a sin(ωt) cos(ωt)."""
    w, a = p["omega"], p["amplitude"]
    x = p["center"][0] + a * np.sin(w * t)
    y = p["center"][1] + a * np.sin(w * t) * np.cos(w * t)
    return np.c_[x, y, np.full_like(t, p["z"]), np.full_like(t, math.radians(p["yaw_deg"]))]
