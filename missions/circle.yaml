name: circle
description: A 0.8 m circle at 1.2 m altitude, nose along the path, one lap in about 31 s.
frame: enu
reference:
  generator: circle
  parameters: {radius: 0.8, omega: 0.2, z: 1.2, face_along_path: true}
  samples: {start: 0.0, stop: 31.5, step: 0.5}
timing:
  waypoint_rate: 2.0
  setpoint_rate: 20
learning:
  law: p-type
  gain: [0.2, 0.2, 0.0, 0.0]
  stop_mse: 0.005
  iterations: 5
safety:
  fence: {min: [-1.5, -1.5, 0.4], max: [1.5, 1.5, 2.0]}
  max_speed: 1.5
