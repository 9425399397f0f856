import numpy as np

from . import CENTER, HEIGHT, Setting, shape


@shape("figure-eight-3d", Setting("amplitude", "positive", 1.0, "m", "half the width along x"),
       Setting("omega", "positive", 0.3, "rad/s", "angular rate: one lap in 2π/omega s"), HEIGHT,
       Setting("z_amplitude", "number", 0.3, "m", "climb and sink about z"),
       Setting("yaw_amplitude_deg", "number", 30.0, "deg", "nose swing each way"), CENTER)
def figure_eight_3d(t, p):
    """A figure-eight that climbs, sinks and swings its nose: all four setpoint axes move."""
    w, a = p["omega"], p["amplitude"]
    x = p["center"][0] + a * np.sin(w * t)
    y = p["center"][1] + 0.5 * a * np.sin(2 * w * t)
    z = p["z"] + p["z_amplitude"] * np.sin(w * t)
    yaw = np.radians(p["yaw_amplitude_deg"]) * np.sin(w * t)
    return np.c_[x, y, z, yaw]
