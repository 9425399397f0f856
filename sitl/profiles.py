"""Named disturbance profiles (see sitl/disturbances.py for what each part does). Kept apart from
the compiled disturbance model so command lines can list them without loading numba."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    steady_wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # NED, m/s
    gust_amplitude: float = 0.0  # m/s, RMS over space per axis
    gust_wavelength: float = 1.5  # m, typical
    bias_amplitude: float = 0.0  # m, RMS over space per horizontal axis
    bias_vertical: float = 0.0  # m, RMS over space of the altitude bias
    bias_wavelength: float = 2.0  # m, typical
    attitude_bias: tuple[float, float] = (0.0, 0.0)  # rad, believed minus true (roll, pitch)
    turbulence_sigma: float = 0.0  # m/s per axis
    turbulence_time_constant: float = 1.0  # s
    position_noise_sigma: float = 0.0  # m per axis
    position_noise_time_constant: float = 0.1  # s
    velocity_noise_sigma: float = 0.0  # m/s per axis
    attitude_noise_sigma: float = 0.0  # rad per axis
    # NED m added to the estimate everywhere: the local frame's origin is not where the vehicle
    # stands (GPS/baro height: the ground reads tens of cm off local z = 0).
    estimate_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    environment_seed: int = 2024


PROFILES: dict[str, Profile] = {
    "calm": Profile("calm", "no wind, no bias, no noise: the autopilot's own tracking error only"),
    "lab": Profile(
        "lab",
        "small indoor lab (the seed's setting): a draught of 0.5 m/s, air-conditioning gusts fixed in the "
        "room, an IMU 1-2 degrees off level, an optical-flow/sonar position bias of a few cm that depends "
        "on position, mm-level estimator noise and faint turbulence",
        steady_wind=(0.4, -0.3, 0.0),
        gust_amplitude=0.4,
        gust_wavelength=1.2,
        bias_amplitude=0.03,
        bias_vertical=0.01,
        bias_wavelength=1.5,
        attitude_bias=(0.03, -0.02),
        turbulence_sigma=0.02,
        turbulence_time_constant=0.5,
        position_noise_sigma=0.003,
        position_noise_time_constant=0.15,
        velocity_noise_sigma=0.01,
        attitude_noise_sigma=0.002,
    ),
    "gusty": Profile(
        "gusty",
        "a draughty hall: stronger steady wind and gusts, larger non-repeatable turbulence and noise",
        steady_wind=(0.6, 0.3, 0.0),
        gust_amplitude=0.5,
        gust_wavelength=2.0,
        bias_amplitude=0.05,
        bias_vertical=0.02,
        bias_wavelength=2.0,
        attitude_bias=(0.035, -0.025),
        turbulence_sigma=0.25,
        turbulence_time_constant=1.0,
        position_noise_sigma=0.01,
        position_noise_time_constant=0.2,
        velocity_noise_sigma=0.03,
        attitude_noise_sigma=0.004,
    ),
    "gps": Profile(
        "gps",
        "outdoors on GPS-class positioning (PX4's stock SITL sensors): calm air, but the position "
        "estimate wanders tens of cm over seconds and the ground is 0.7 m off the local frame's z = 0",
        steady_wind=(0.3, -0.2, 0.0),
        gust_amplitude=0.2,
        gust_wavelength=3.0,
        attitude_bias=(0.01, -0.01),
        turbulence_sigma=0.1,
        turbulence_time_constant=1.0,
        position_noise_sigma=0.15,
        position_noise_time_constant=3.0,
        velocity_noise_sigma=0.05,
        attitude_noise_sigma=0.003,
        estimate_offset=(0.4, -0.3, -0.7),
    ),
}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown disturbance profile {name!r}; choose one of {', '.join(PROFILES)}") from None
