name: lemniscate
description: >
  The seed paper's experiment: a lemniscate x = sin(0.3 t), y = sin(0.3 t) cos(0.3 t) at 1 m
  altitude, sampled at t = 0, 0.5, ..., 21 and flown at 1 waypoint per second, learned with the
  P-type law u_{k+1} = u_k + diag(0.2, 0.2, 0, 0) e_k for 5 iterations, judged against 0.01 m^2.
frame: enu            # x east, y north, z up (the seed's frame); sent to the vehicle as NED
reference:
  generator: lemniscate
  parameters: {amplitude: 1.0, omega: 0.3, z: 1.0, yaw_deg: 0.0}
  samples: {start: 0.0, stop: 21.0, step: 0.5}
timing:
  waypoint_rate: 1.0  # rows per second: each row is held for 1 s
  setpoint_rate: 20   # Hz: the active row is re-sent so the offboard signal never lapses
  settle: {position_tolerance: 0.05, speed_tolerance: 0.05, drift_tolerance: 0.003, hold: 2.0, timeout: 60}
  hover_after: 2.0
learning:
  law: p-type
  gain: [0.2, 0.2, 0.0, 0.0]   # Γ over (x, y, z, yaw), seed eq. 18
  stop_mse: 0.01               # m^2
  iterations: 5                # learning iterations after the baseline flight (u_1 ... u_5)
  stop_on_criterion: false     # the seed flew all 5 and judged the result against stop_mse
safety:
  fence: {min: [-1.6, -1.6, 0.3], max: [1.6, 1.6, 2.0]}
  max_correction: 0.5          # m between a learned row and its reference row
  max_step: 0.5                # m between consecutive rows
  max_speed: 1.5               # m/s implied by the row steps at the waypoint rate
  max_tracking_error: 0.8      # m: abort a repetition beyond this
  on_violation: refuse
  on_abort: return             # after an abort: hold, fly back to the first row, land there
  on_interrupt: land           # after Ctrl-C/SIGTERM: hold, then land (or: hold)
