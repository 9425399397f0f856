name: lemniscate-gps
description: >
  The seed's lemniscate (x = sin(0.3 t), y = sin(0.3 t) cos(0.3 t), 1 waypoint per second) with
  limits for a vehicle on GPS-class positioning, whose own estimate wanders tens of cm in hover:
  1.5 m above the take-off point (its height reads up to 0.6 m off: the seed's 1 m left PX4 SIH
  on stock sensors touching the ground once), a looser settle, a wider fence and tracking-error
  limit, and a filtered law that learns what repeats along the path and not the noise of one flight.
frame: enu            # x east, y north, z up; relative to where the vehicle armed
reference:
  generator: lemniscate
  parameters: {amplitude: 1.0, omega: 0.3, z: 1.5, yaw_deg: 0.0}
  samples: {start: 0.0, stop: 21.0, step: 0.5}
timing:
  waypoint_rate: 1.0
  setpoint_rate: 20
  # GPS-class hover: the estimate moves 0.1-0.7 m; still means within that, near the start.
  settle: {position_tolerance: 0.4, speed_tolerance: 0.6, drift_tolerance: 0.15, start_tolerance: 0.8, hold: 2.0, timeout: 60}
  hover_after: 2.0
learning:
  # Most of the error of a GPS-class vehicle is its own wander, different every flight: the
  # filtered law learns only what varies slowly along the path (the loop's lag, steady wind) and
  # leaves the row-to-row noise out of the next table.
  law: p-type-filtered
  gain: [0.3, 0.3, 0.0, 0.0]
  options: {lead: 1, q_bandwidth: 0.1}
  stop_mse: 0.05
  iterations: 5
  stop_on_criterion: false
safety:
  # Judged on the estimate, whose height reads up to 0.6 m off on GPS/baro: a floor at 0.1 m.
  fence: {min: [-2.5, -2.5, 0.1], max: [2.5, 2.5, 3.0]}
  max_correction: 0.5
  max_step: 0.6
  max_speed: 1.5
  max_tracking_error: 1.8
  on_violation: clip
  on_abort: return
  on_interrupt: land
