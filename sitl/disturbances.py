"""Seeded disturbances, split the way ILC cares about:

repeatable (the same on every repetition of a mission, so learning can cancel it)
  - steady wind, m/s (NED)
  - a gust field fixed in space: wind that depends on where the vehicle is, not on when
  - an estimator bias fixed in space: the position the vehicle believes minus the truth,
    depending on position (optical-flow scale, a tilted floor seen by the sonar, ...)
  - an attitude bias (IMU mounted slightly crooked, accelerometers off calibration): the vehicle
    holds "level" while tilted, so it leans on its position loop, which has no integrator

non-repeatable (different on every repetition; no law can learn it)
  - turbulence: first-order Gauss-Markov wind, per axis
  - estimator noise: Gauss-Markov position noise, white velocity and attitude noise

The spatial fields are sums of a few plane waves whose directions, wavelengths and phases come
from the profile's environment seed, so "the lab" is the same lab on every run. The non-repeatable
part draws from the run's seed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .profiles import Profile

_MODES = 6  # plane waves per spatial field


def _plane_waves(rng: np.random.Generator, rms: np.ndarray, wavelength: float) -> np.ndarray:
    """Rows (kx, ky, kz, phase, ax, ay, az): field(p) = sum a * sin(k.p + phase)."""
    waves = np.zeros((_MODES, 7))
    for i in range(_MODES):
        direction = rng.normal(size=3)
        direction[2] *= 0.3  # rooms vary more across the floor than with height
        direction /= np.linalg.norm(direction)
        length = wavelength * rng.uniform(0.6, 1.6)
        waves[i, :3] = direction * 2.0 * math.pi / length
        waves[i, 3] = rng.uniform(0.0, 2.0 * math.pi)
        # sin has RMS 1/sqrt(2); the sum of N such waves has RMS sqrt(N/2) per unit amplitude.
        waves[i, 4:] = rms * rng.normal(size=3) * math.sqrt(2.0 / _MODES)
    return waves


@njit(cache=True)
def evaluate_field(waves, p, out):
    for j in range(3):
        out[j] = 0.0
    for i in range(waves.shape[0]):
        s = math.sin(waves[i, 0] * p[0] + waves[i, 1] * p[1] + waves[i, 2] * p[2] + waves[i, 3])
        for j in range(3):
            out[j] += waves[i, 4 + j] * s


class Disturbances:
    """Evaluated once per autopilot period; keeps its parts apart so a log can tell them apart."""

    _BLOCK = 512  # periods of random numbers drawn at once

    def __init__(self, profile: Profile, seed: int, dt: float):
        self.profile = profile
        self.seed = seed
        self.dt = dt
        env = np.random.default_rng(profile.environment_seed)
        self.gust_waves = _plane_waves(env, np.full(3, profile.gust_amplitude) * (1.0, 1.0, 0.3),
                                       profile.gust_wavelength)
        self.bias_waves = _plane_waves(env, np.array([profile.bias_amplitude, profile.bias_amplitude,
                                                      profile.bias_vertical]), profile.bias_wavelength)
        self.steady_wind = np.array(profile.steady_wind, dtype=float)
        self._rng = np.random.default_rng(seed)
        turb_a = math.exp(-dt / profile.turbulence_time_constant)
        noise_a = math.exp(-dt / profile.position_noise_time_constant)
        # First-order Gauss-Markov: x' = a x + sigma sqrt(1 - a^2) n keeps the variance at sigma^2.
        self._coefficients = np.array([
            turb_a, profile.turbulence_sigma * math.sqrt(1.0 - turb_a ** 2),
            noise_a, profile.position_noise_sigma * math.sqrt(1.0 - noise_a ** 2),
            profile.velocity_noise_sigma, profile.attitude_noise_sigma,
        ])
        self._normals = np.empty((0, 12))
        self._next = 0
        # Current values, refreshed by update().
        self.gust = np.zeros(3)
        self.turbulence = self._rng.normal(size=3) * profile.turbulence_sigma
        self.bias = np.zeros(3)
        self.position_noise = self._rng.normal(size=3) * profile.position_noise_sigma
        self.velocity_noise = np.zeros(3)
        self.attitude_noise = np.zeros(3)
        self.attitude_bias = np.array([*profile.attitude_bias, 0.0])
        self.wind = np.zeros(3)
        self._offset = np.array(profile.estimate_offset, dtype=float) if any(profile.estimate_offset) else None

    def update(self, true_position: np.ndarray) -> None:
        if self._next >= len(self._normals):
            self._normals = self._rng.standard_normal((self._BLOCK, 12))
            self._next = 0
        _update(self._normals[self._next], self._coefficients, self.gust_waves, self.bias_waves, true_position,
                self.steady_wind, self.turbulence, self.position_noise, self.velocity_noise, self.attitude_noise,
                self.gust, self.bias, self.wind)
        if self._offset is not None:
            self.bias += self._offset  # repeatable everywhere: part of the estimator's bias
        self._next += 1


@njit(cache=True)
def _update(n, c, gust_waves, bias_waves, p, steady, turbulence, pos_noise, vel_noise, att_noise, gust, bias, wind):
    evaluate_field(gust_waves, p, gust)
    evaluate_field(bias_waves, p, bias)
    for i in range(3):
        turbulence[i] = c[0] * turbulence[i] + c[1] * n[i]
        pos_noise[i] = c[2] * pos_noise[i] + c[3] * n[3 + i]
        vel_noise[i] = c[4] * n[6 + i]
        att_noise[i] = c[5] * n[9 + i]
        wind[i] = steady[i] + gust[i] + turbulence[i]
