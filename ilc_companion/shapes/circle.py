import math

import numpy as np

from . import CENTER, HEIGHT, YAW, Setting, shape


@shape("circle", Setting("radius", "positive", 1.0, "m", "radius"),
       Setting("omega", "nonzero", 0.3, "rad/s", "angular rate; negative flies clockwise"), HEIGHT, YAW,
       Setting("face_along_path", "bool", False, "", "nose along the path (instead of yaw_deg)"), CENTER)
def circle(t, p):
    """A circle, the nose fixed or along the path."""
    w, r = p["omega"], p["radius"]
    angle = w * t
    x = p["center"][0] + r * np.cos(angle)
    y = p["center"][1] + r * np.sin(angle)
    if p["face_along_path"]:
        yaw = angle + math.copysign(math.pi / 2, w)
    else:
        yaw = np.full_like(t, math.radians(p["yaw_deg"]))
    return np.c_[x, y, np.full_like(t, p["z"]), yaw]
