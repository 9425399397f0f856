name: lemniscate-fast
description: >
  The seed's lemniscate at three times its speed, in real time: x = sin(0.9 t), y = sin(0.9 t)
  cos(0.9 t) at 1 m, 1.27 m/s and 1.6 m/s^2 at its peak, one lap sampled every 0.1 s and flown
  at 10 waypoints per second as a spline with velocity and acceleration feed-forward; its clock
  speeds up from rest over 1.5 s and slows to rest, where it dwells 1 s. Learned by the filtered
  P-type law with a lead of two rows (the loop's lag at this speed).
frame: enu
reference:
  generator: lemniscate
  parameters: {amplitude: 1.0, omega: 0.9, z: 1.0, yaw_deg: 0.0}
  samples: {start: 0.0, stop: 9.5, step: 0.1, ramp: 1.5, dwell: 1.0}
timing:
  waypoint_rate: 10.0          # the rows' own spacing: real time
  setpoint_rate: 50            # Hz: the path's point, sent with its motion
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
  fence: {min: [-2.0, -2.0, 0.3], max: [2.0, 2.0, 2.2]}
  max_correction: 1.0
  max_step: 0.5
  max_speed: 2.5
  max_acceleration: 5.0
  max_tracking_error: 1.0
  on_violation: refuse
  on_abort: return
  on_interrupt: land
