name: rectangle
description: >
  An inspection loop around a 2 m x 1 m box at 1 m altitude, corners included, one lap in 30 s:
  the sharp corners are where a PD autopilot overshoots and learning helps most.
frame: enu
reference:
  generator: rectangle
  parameters: {width: 2.0, length: 1.0, period: 30.0, z: 1.0}
  samples: {start: 0.0, stop: 30.0, step: 0.5}
timing:
  waypoint_rate: 2.0
  setpoint_rate: 20
learning:
  law: p-type
  gain: [0.2, 0.2, 0.0, 0.0]
  stop_mse: 0.005
  iterations: 5
safety:
  fence: {min: [-1.6, -1.1, 0.4], max: [1.6, 1.1, 1.8]}
  max_speed: 1.5
