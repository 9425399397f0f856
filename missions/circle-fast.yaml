name: circle-fast
description: >
  A 1 m circle at 1.5 m/s (2.25 m/s^2 towards its centre) at 1.2 m, one lap sampled every 0.1 s
  and flown at 10 waypoints per second as a spline with velocity and acceleration feed-forward;
  its clock speeds up from rest over 1.5 s and slows to rest, where it dwells 1 s. Learned by the
  filtered P-type law with a lead of two rows.
frame: enu
reference:
  generator: circle
  parameters: {radius: 1.0, omega: 1.5, z: 1.2}
  samples: {start: 0.0, stop: 6.7, step: 0.1, ramp: 1.5, dwell: 1.0}
timing:
  waypoint_rate: 10.0
  setpoint_rate: 50
  interpolation: spline
  feed_forward: velocity+acceleration
learning:
  law: p-type-filtered
  gain: [0.7, 0.7, 0.7, 0.0]
  options: {lead: 2, q_bandwidth: 0.2}
  stop_mse: 0.0001
  iterations: 5
  stop_on_criterion: false
safety:
  fence: {min: [-1.8, -1.8, 0.4], max: [1.8, 1.8, 2.2]}
  max_correction: 1.0
  max_step: 0.5
  max_speed: 2.5
  max_acceleration: 5.0
  max_tracking_error: 1.0
  on_violation: refuse
  on_abort: return
  on_interrupt: land
