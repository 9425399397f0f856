name: figure-eight-3d
description: >
  A figure-eight that climbs and sinks 0.3 m and swings the nose 30 degrees each way: all four
  setpoint axes move, so the z and yaw gains of the learning law matter here.
frame: enu
reference:
  generator: figure-eight-3d
  parameters: {amplitude: 1.0, omega: 0.25, z: 1.2, z_amplitude: 0.3, yaw_amplitude_deg: 30}
  samples: {start: 0.0, stop: 25.0, step: 0.5}
timing:
  waypoint_rate: 1.0
  setpoint_rate: 20
learning:
  law: p-type
  gain: [0.2, 0.2, 0.2, 0.0]
  stop_mse: 0.01
  iterations: 5
safety:
  fence: {min: [-1.6, -1.6, 0.5], max: [1.6, 1.6, 2.0]}
  max_speed: 1.5
