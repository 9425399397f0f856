name: lemniscate-race
description: >
  The seed's lemniscate at five times its speed: omega 1.5 rad/s, 2.1 m/s and 4.5 m/s^2 at its
  peak, for a 1 kg quadrotor such as PX4 SIH's (the Mambo's 0.35 rad tilt limit allows about
  3.6 m/s^2: too fast for it). Flown as a spline with velocity and acceleration feed-forward and
  learned on a speed schedule: two flights at half speed, two at three quarters, then full speed,
  each stage's correction carried on to the next.
frame: enu
reference:
  generator: lemniscate
  parameters: {amplitude: 1.0, omega: 1.5, z: 1.2, yaw_deg: 0.0}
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
  iterations: 7
  stop_on_criterion: false
  speeds: [0.5, 0.75, 1.0]
  flights_per_speed: 2
safety:
  fence: {min: [-2.0, -2.0, 0.4], max: [2.0, 2.0, 2.4]}
  max_correction: 1.0
  max_step: 0.5
  max_speed: 3.0
  max_acceleration: 8.0
  max_tracking_error: 1.2
  on_violation: refuse
  on_abort: return
  on_interrupt: land
