"""Rigid-body physics of an X quadrotor: quaternion attitude, rotor thrust and drag torque,
first-order motor lag, rotor saturation, aerodynamic drag and ground contact.

World frame NED (z down), body frame FRD. The state is one flat float64 array so the
compiled kernels can step it without Python overhead:

    [0:3]  position, world NED, m          [3:6]   velocity, world NED, m/s
    [6:10] attitude quaternion (w, x, y, z), body to world
    [10:13] angular rate, body, rad/s      [13:17] rotor speeds, rad/s
    [17]   1.0 while resting on the ground

Integration is classical RK4 at the vehicle's physics rate (1 kHz by default). Ground contact is
a unilateral constraint applied between steps: a vehicle touching down stops (inelastic), and a
vehicle on the ground stays put until its rotors lift more than it weighs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .vehicle import Vehicle

STATE_SIZE = 18
POS, VEL, QUAT, RATE, ROTORS, ON_GROUND = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17), 17

# Layout of the packed parameter vector handed to the kernels.
_P_MASS, _P_IXX, _P_IYY, _P_IZZ, _P_KT, _P_KQ, _P_WMAX, _P_WMIN, _P_TAU, _P_C1, _P_C2, _P_CROT, _P_G = range(13)
_P_RX, _P_RY, _P_SPIN = 13, 17, 21
PARAM_SIZE = 25


def pack_parameters(vehicle: Vehicle) -> np.ndarray:
    a = vehicle.airframe
    p = np.zeros(PARAM_SIZE)
    p[:_P_RX] = (a.mass, *a.inertia, a.thrust_coefficient, a.torque_coefficient, a.max_rotor_speed,
                 a.min_rotor_speed, a.motor_time_constant, a.drag_linear, a.drag_quadratic,
                 a.rotational_drag, vehicle.gravity)
    xy = a.rotor_xy()
    p[_P_RX:_P_RX + 4] = xy[:, 0]
    p[_P_RY:_P_RY + 4] = xy[:, 1]
    p[_P_SPIN:_P_SPIN + 4] = a.rotor_spin
    return p


@njit(cache=True)
def _derivative(s, w_cmd, wind, p, out):
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    wx, wy, wz = s[10], s[11], s[12]
    thrust = 0.0
    tau_x = 0.0
    tau_y = 0.0
    tau_z = 0.0
    for i in range(4):
        w = s[13 + i]
        f = p[_P_KT] * w * w
        thrust += f
        # Thrust acts along body -z at hub (x_i, y_i): torque r x f = (-y_i f, x_i f, 0).
        tau_x -= p[_P_RY + i] * f
        tau_y += p[_P_RX + i] * f
        tau_z -= p[_P_SPIN + i] * p[_P_KQ] * w * w
        # Motor lag towards the saturated command.
        cmd = min(max(w_cmd[i], p[_P_WMIN]), p[_P_WMAX])
        out[13 + i] = (cmd - w) / p[_P_TAU]
    # Body z axis expressed in the world frame (third column of R).
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    m = p[_P_MASS]
    vrx, vry, vrz = s[3] - wind[0], s[4] - wind[1], s[5] - wind[2]
    speed = math.sqrt(vrx * vrx + vry * vry + vrz * vrz)
    drag = p[_P_C1] + p[_P_C2] * speed
    out[0] = s[3]
    out[1] = s[4]
    out[2] = s[5]
    out[3] = (-thrust * r13 - drag * vrx) / m
    out[4] = (-thrust * r23 - drag * vry) / m
    out[5] = (-thrust * r33 - drag * vrz) / m + p[_P_G]
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    ixx, iyy, izz = p[_P_IXX], p[_P_IYY], p[_P_IZZ]
    crot = p[_P_CROT]
    out[10] = (tau_x - crot * wx - (izz - iyy) * wy * wz) / ixx
    out[11] = (tau_y - crot * wy - (ixx - izz) * wz * wx) / iyy
    out[12] = (tau_z - crot * wz - (iyy - ixx) * wx * wy) / izz
    out[17] = 0.0


@njit(cache=True)
def _vertical_force(s, p):
    """Net world-z force (NED, positive down) from rotors and gravity at state s."""
    qx, qy = s[7], s[8]
    thrust = 0.0
    for i in range(4):
        thrust += p[_P_KT] * s[13 + i] * s[13 + i]
    return -thrust * (1.0 - 2.0 * (qx * qx + qy * qy)) + p[_P_MASS] * p[_P_G]


@njit(cache=True)
def _rest_on_ground(s):
    """Put the vehicle at rest on the ground, level, keeping its heading."""
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    s[2] = 0.0
    for i in range(3, 6):
        s[i] = 0.0
    s[6] = math.cos(0.5 * yaw)
    s[7] = 0.0
    s[8] = 0.0
    s[9] = math.sin(0.5 * yaw)
    for i in range(10, 13):
        s[i] = 0.0
    s[17] = 1.0


@njit(cache=True)
def step_rk4(s, w_cmd, wind, p, dt, n):
    """Advance state s in place by n RK4 steps of dt with constant rotor commands and wind."""
    k1 = np.empty(STATE_SIZE)
    k2 = np.empty(STATE_SIZE)
    k3 = np.empty(STATE_SIZE)
    k4 = np.empty(STATE_SIZE)
    tmp = np.empty(STATE_SIZE)
    for _ in range(n):
        was_on_ground = s[17] > 0.5
        x0, y0 = s[0], s[1]
        _derivative(s, w_cmd, wind, p, k1)
        for i in range(STATE_SIZE):
            tmp[i] = s[i] + 0.5 * dt * k1[i]
        _derivative(tmp, w_cmd, wind, p, k2)
        for i in range(STATE_SIZE):
            tmp[i] = s[i] + 0.5 * dt * k2[i]
        _derivative(tmp, w_cmd, wind, p, k3)
        for i in range(STATE_SIZE):
            tmp[i] = s[i] + dt * k3[i]
        _derivative(tmp, w_cmd, wind, p, k4)
        for i in range(STATE_SIZE):
            s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        norm = math.sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9])
        for i in range(6, 10):
            s[i] /= norm
        if was_on_ground:
            if _vertical_force(s, p) >= 0.0:
                # Static friction: a resting vehicle does not slide in the wind.
                s[0], s[1] = x0, y0
                _rest_on_ground(s)
            else:
                s[17] = 0.0
        elif s[2] >= 0.0:
            # Touchdown: the skids stop the vehicle (no bounce, no falling through).
            _rest_on_ground(s)


class Physics:
    """The airframe's true state and its integration; knows nothing of controllers or sensors."""

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.parameters = pack_parameters(vehicle)
        self.dt = 1.0 / vehicle.physics_rate
        self.state = np.zeros(STATE_SIZE)
        self.reset()

    def reset(self, position=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        self.state[:] = 0.0
        self.state[POS] = position
        self.state[QUAT] = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        self.state[ON_GROUND] = 1.0 if position[2] >= 0.0 else 0.0
        if position[2] >= 0.0:
            self.state[2] = 0.0

    def step(self, rotor_command: np.ndarray, wind: np.ndarray, duration: float) -> None:
        """Integrate for `duration` seconds (a whole number of physics steps)."""
        n = int(round(duration / self.dt))
        step_rk4(self.state, rotor_command, wind, self.parameters, self.dt, n)

    @property
    def position(self) -> np.ndarray:
        return self.state[POS]

    @property
    def velocity(self) -> np.ndarray:
        return self.state[VEL]

    @property
    def quaternion(self) -> np.ndarray:
        return self.state[QUAT]

    @property
    def body_rates(self) -> np.ndarray:
        return self.state[RATE]

    @property
    def rotor_speeds(self) -> np.ndarray:
        return self.state[ROTORS]

    @property
    def on_ground(self) -> bool:
        return self.state[ON_GROUND] > 0.5


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians, ZYX convention, from a (w, x, y, z) quaternion."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
