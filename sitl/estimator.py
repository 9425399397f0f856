"""State estimator: what the vehicle believes. Flying on the estimate (not the truth) is what makes
an estimator bias a tracking error that only an outside reference could reveal, as on the seed's
Mambo (sonar, barometer, optical flow and IMU in a Kalman filter).

The filter itself is not simulated; its output is: truth + a position-dependent bias + noise,
with the statistics given by the disturbance profile. It reports no position until it has
converged (a few seconds after boot, as an EKF waiting for its first good fixes).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .commander import Estimate
from .disturbances import Disturbances
from .physics import Physics


@njit(cache=True)
def _estimate(s, bias, pos_noise, vel_noise, att_bias, att_noise, pos, vel, euler, quat, rates):
    for i in range(3):
        pos[i] = s[i] + bias[i] + pos_noise[i]
        vel[i] = s[3 + i] + vel_noise[i]
        rates[i] = s[10 + i]
    w, x, y, z = s[6], s[7], s[8], s[9]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)) + att_bias[0] + att_noise[0]
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x)))) + att_bias[1] + att_noise[1]
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)) + att_noise[2]
    yaw = (yaw + math.pi) % (2.0 * math.pi) - math.pi
    euler[0], euler[1], euler[2] = roll, pitch, yaw
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    quat[0] = cr * cp * cy + sr * sp * sy
    quat[1] = sr * cp * cy - cr * sp * sy
    quat[2] = cr * sp * cy + sr * cp * sy
    quat[3] = cr * cp * sy - sr * sp * cy


class Estimator:
    def __init__(self, convergence_time: float = 1.0):
        self.convergence_time = convergence_time
        self.estimate = Estimate(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                                 np.zeros(3), False)

    def update(self, now: float, physics: Physics, disturbances: Disturbances) -> Estimate:
        e = self.estimate
        _estimate(physics.state, disturbances.bias, disturbances.position_noise, disturbances.velocity_noise,
                  disturbances.attitude_bias, disturbances.attitude_noise, e.position, e.velocity, e.euler,
                  e.quaternion, e.body_rates)
        e.position_valid = now >= self.convergence_time
        return e
