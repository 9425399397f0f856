"""The closed autopilot: the seed paper's cascaded PD/PID loops (eqs. 10-15) at 200 Hz.

Frames: world NED, body FRD, attitude as ZYX Euler angles from the estimator. Gains are the seed's
Table 1 magnitudes; the signs below make each loop stabilising in NED:

    position (eq. 10), on the yaw-rotated (body-frame) error e_b, velocity v_b and the setpoint's
    velocity and acceleration feed-forward vff_b, a_b:
        pitch_cmd = -Kp e_bx + Kd (v_bx - vff_bx) - a_bx / g    (nose down to go forward)
        roll_cmd  = +Kp e_by - Kd (v_by - vff_by) + a_by / g    (right side down to go right)
    attitude (eq. 11):  tau = Kp e_angle + Ki integral(e_angle) - Kd body_rate
    yaw (eq. 12):       tau_z = Kp wrap(e_yaw) - Kd (r - yaw_rate_ff)
    altitude (eq. 13):  F = (m g + m a_up + Kp e_up + Ki integral(e_up) - Kd (v_up - vff_up))
                            / (cos roll cos pitch)
                        (the D term acts on vertical velocity; m g is the hover feed-forward)
    mixer (eqs. 14-15): rotor speed^2 = M^-1 [F, tau_x, tau_y, tau_z], with yaw given up first
                        and then roll/pitch when a rotor would saturate.

The seed flies position alone: its D terms damp on the vehicle's velocity, so a moving setpoint is
followed Kd/Kp * speed behind. The feed-forward terms (PX4's offboard velocity, acceleration and
yaw rate) are not in the seed; with all of them zero every expression below is exactly the seed's
(x - 0.0 and x + 0.0 are x in IEEE arithmetic), so a position-only flight is bit-for-bit the same.
The acceleration enters as tilt a/g, the small-angle thrust direction that gives it.

Not in the seed, but in every real autopilot: a tilt limit, thrust limits, integrator clamps
(anti-windup), tilt compensation of thrust, and integrators that reset while landed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .vehicle import Vehicle

# Packed gains/limits for the kernel.
(_G_POS_P, _G_POS_D, _G_ROLL_P, _G_PITCH_P, _G_ROLL_I, _G_PITCH_I, _G_ROLL_D, _G_PITCH_D, _G_YAW_P,
 _G_YAW_D, _G_ALT_P, _G_ALT_I, _G_ALT_D, _G_MAX_TILT, _G_ATT_ILIM, _G_ALT_ILIM, _G_MASS, _G_GRAVITY,
 _G_MIN_THRUST, _G_MAX_THRUST, _G_W2_MIN, _G_W2_MAX) = range(22)
GAIN_SIZE = 22

# Controller memory: roll, pitch and altitude integrators, then the last commands (diagnostics).
I_ROLL, I_PITCH, I_ALT, CMD_ROLL, CMD_PITCH, CMD_THRUST = range(6)
CONTROLLER_STATE_SIZE = 6


def mixer_matrix(vehicle: Vehicle) -> np.ndarray:
    """M of eq. 15: [F, tau_x, tau_y, tau_z] = M @ rotor_speed^2, from the rotor layout."""
    a = vehicle.airframe
    xy = a.rotor_xy()
    k_t, k_q = a.thrust_coefficient, a.torque_coefficient
    return np.array([
        [k_t] * 4,
        list(-xy[:, 1] * k_t),
        list(xy[:, 0] * k_t),
        [-s * k_q for s in a.rotor_spin],
    ])


def pack_gains(vehicle: Vehicle) -> np.ndarray:
    g, a = vehicle.autopilot, vehicle.airframe
    packed = np.zeros(GAIN_SIZE)
    packed[:_G_MASS] = (g.position_p, g.position_d, g.roll_p, g.pitch_p, g.roll_i, g.pitch_i, g.roll_d,
                        g.pitch_d, g.yaw_p, g.yaw_d, g.altitude_p, g.altitude_i, g.altitude_d, g.max_tilt,
                        g.attitude_integral_limit, g.altitude_integral_limit)
    packed[_G_MASS] = a.mass
    packed[_G_GRAVITY] = vehicle.gravity
    packed[_G_MIN_THRUST] = g.min_thrust_fraction * vehicle.weight
    packed[_G_MAX_THRUST] = 4.0 * a.thrust_coefficient * a.max_rotor_speed ** 2
    packed[_G_W2_MIN] = a.min_rotor_speed ** 2
    packed[_G_W2_MAX] = a.max_rotor_speed ** 2
    return packed


@njit(cache=True)
def _wrap_pi(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _largest_scale(base, direction, lo, hi):
    """Largest s in [0, 1] keeping base + s * direction within [lo, hi] (base assumed inside)."""
    s = 1.0
    for i in range(4):
        v = base[i] + direction[i]
        if v > hi and direction[i] > 0.0:
            s = min(s, (hi - base[i]) / direction[i])
        elif v < lo and direction[i] < 0.0:
            s = min(s, (lo - base[i]) / direction[i])
    return max(0.0, s)


@njit(cache=True)
def _mix(thrust, tau_x, tau_y, tau_z, m_inv, w2_min, w2_max, out):
    """Rotor speed commands for the wrench, giving up yaw, then roll/pitch, at saturation."""
    base = np.empty(4)
    rp = np.empty(4)
    yaw = np.empty(4)
    for i in range(4):
        base[i] = m_inv[i, 0] * thrust
        rp[i] = m_inv[i, 1] * tau_x + m_inv[i, 2] * tau_y
        yaw[i] = m_inv[i, 3] * tau_z
    for i in range(4):
        base[i] = min(max(base[i], w2_min), w2_max)
    s_rp = _largest_scale(base, rp, w2_min, w2_max)
    for i in range(4):
        base[i] += s_rp * rp[i]
    s_yaw = _largest_scale(base, yaw, w2_min, w2_max)
    for i in range(4):
        w2 = min(max(base[i] + s_yaw * yaw[i], w2_min), w2_max)
        out[i] = math.sqrt(w2)


@njit(cache=True)
def control_step(pos, vel, euler, rates, sp_pos, sp_vel, sp_acc, sp_yaw, sp_yaw_rate, g, m_inv, state, dt, out):
    """One 200 Hz autopilot period: estimated state + setpoint (position, velocity and
    acceleration feed-forward, yaw, yaw-rate feed-forward) -> rotor speed commands (out)."""
    roll, pitch, yaw = euler[0], euler[1], euler[2]
    cy, sy = math.cos(yaw), math.sin(yaw)
    # Outer loop (eq. 10), in the yaw-rotated frame; damping acts on the velocity relative to the
    # feed-forward, and the acceleration feed-forward is the tilt that gives it.
    en, ee = sp_pos[0] - pos[0], sp_pos[1] - pos[1]
    e_bx, e_by = cy * en + sy * ee, -sy * en + cy * ee
    dvn, dve = vel[0] - sp_vel[0], vel[1] - sp_vel[1]
    dv_bx, dv_by = cy * dvn + sy * dve, -sy * dvn + cy * dve
    a_bx, a_by = cy * sp_acc[0] + sy * sp_acc[1], -sy * sp_acc[0] + cy * sp_acc[1]
    pitch_cmd = -g[_G_POS_P] * e_bx + g[_G_POS_D] * dv_bx - a_bx / g[_G_GRAVITY]
    roll_cmd = g[_G_POS_P] * e_by - g[_G_POS_D] * dv_by + a_by / g[_G_GRAVITY]
    tilt = math.sqrt(pitch_cmd * pitch_cmd + roll_cmd * roll_cmd)
    if tilt > g[_G_MAX_TILT]:
        pitch_cmd *= g[_G_MAX_TILT] / tilt
        roll_cmd *= g[_G_MAX_TILT] / tilt
    # Attitude loop (eq. 11) with clamped integrators.
    e_roll, e_pitch = roll_cmd - roll, pitch_cmd - pitch
    lim = g[_G_ATT_ILIM]
    if g[_G_ROLL_I] > 0.0:
        state[I_ROLL] = min(max(state[I_ROLL] + e_roll * dt, -lim / g[_G_ROLL_I]), lim / g[_G_ROLL_I])
    if g[_G_PITCH_I] > 0.0:
        state[I_PITCH] = min(max(state[I_PITCH] + e_pitch * dt, -lim / g[_G_PITCH_I]), lim / g[_G_PITCH_I])
    tau_x = g[_G_ROLL_P] * e_roll + g[_G_ROLL_I] * state[I_ROLL] - g[_G_ROLL_D] * rates[0]
    tau_y = g[_G_PITCH_P] * e_pitch + g[_G_PITCH_I] * state[I_PITCH] - g[_G_PITCH_D] * rates[1]
    # Yaw (eq. 12).
    tau_z = g[_G_YAW_P] * _wrap_pi(sp_yaw - yaw) - g[_G_YAW_D] * (rates[2] - sp_yaw_rate)
    # Altitude (eq. 13): error and velocity taken upwards, around the hover feed-forward, which
    # the acceleration feed-forward adds to (before tilt compensation, like the hover thrust).
    e_up = pos[2] - sp_pos[2]
    v_up, vff_up, a_up = -vel[2], -sp_vel[2], -sp_acc[2]
    if g[_G_ALT_I] > 0.0:
        alim = g[_G_ALT_ILIM] / g[_G_ALT_I]
        state[I_ALT] = min(max(state[I_ALT] + e_up * dt, -alim), alim)
    delta = g[_G_ALT_P] * e_up + g[_G_ALT_I] * state[I_ALT] - g[_G_ALT_D] * (v_up - vff_up)
    tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.5)
    thrust = (g[_G_MASS] * g[_G_GRAVITY] + g[_G_MASS] * a_up + delta) / tilt_cos
    thrust = min(max(thrust, g[_G_MIN_THRUST]), g[_G_MAX_THRUST])
    state[CMD_ROLL] = roll_cmd
    state[CMD_PITCH] = pitch_cmd
    state[CMD_THRUST] = thrust
    _mix(thrust, tau_x, tau_y, tau_z, m_inv, g[_G_W2_MIN], g[_G_W2_MAX], out)


class Autopilot:
    """The sealed cascaded controller. Only the commander's setpoint goes in; rotor speeds come out."""

    IDLE_FRACTION = 0.3  # of hover rotor speed, while armed on the ground

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.dt = 1.0 / vehicle.autopilot.rate
        self.gains = pack_gains(vehicle)
        self.mixer_inverse = np.linalg.inv(mixer_matrix(vehicle))
        self.state = np.zeros(CONTROLLER_STATE_SIZE)
        self.rotor_command = np.zeros(4)
        self._idle_speed = self.IDLE_FRACTION * vehicle.hover_rotor_speed
        self._sp_pos = np.zeros(3)
        self._sp_vel = np.zeros(3)
        self._sp_acc = np.zeros(3)

    def fly(self, pos, vel, euler, rates, sp_pos, sp_yaw, sp_vel=None, sp_acc=None, sp_yaw_rate=0.0) -> np.ndarray:
        """Rotor speeds for one period; the feed-forward (NED m/s, m/s², rad/s) is zero if not given."""
        self._sp_pos[:] = sp_pos
        self._sp_vel[:] = 0.0 if sp_vel is None else sp_vel
        self._sp_acc[:] = 0.0 if sp_acc is None else sp_acc
        control_step(pos, vel, euler, rates, self._sp_pos, self._sp_vel, self._sp_acc, sp_yaw, float(sp_yaw_rate),
                     self.gains, self.mixer_inverse, self.state, self.dt, self.rotor_command)
        return self.rotor_command

    def idle(self) -> np.ndarray:
        self.state[:] = 0.0
        self.rotor_command[:] = self._idle_speed
        return self.rotor_command

    def stop(self) -> np.ndarray:
        self.state[:] = 0.0
        self.rotor_command[:] = 0.0
        return self.rotor_command
