# Parrot Mambo, as modelled in MathWorks' Parrot Minidrone template (vehicleVars.m and siblings),
# plus the airframe effects the seed paper leaves out (motor lag, drag, ground contact).
# SI units throughout. Frame: body FRD (x forward, y right, z down), world NED.
airframe:
  mass: 0.063                        # kg
  inertia: [5.82857e-5, 7.16914e-5, 1.0e-4]   # kg m^2, principal axes (x, y, z)
  rotor_distance: 0.0624             # m, centre to rotor hub, X configuration
  thrust_coefficient: 4.72e-8        # N / (rad/s)^2   (k_T: thrust = k_T w^2)
  torque_coefficient: 1.14e-10       # N m / (rad/s)^2 (k_Q: yaw drag torque = k_Q w^2)
  max_rotor_speed: 2630.0            # rad/s (about 0.327 N per rotor, thrust/weight 2.1)
  min_rotor_speed: 0.0               # rad/s
  motor_time_constant: 0.02          # s, first-order lag from commanded to real rotor speed
  # Rotor layout, from the seed's mixer (eq. 15): rotor 1 back-right, 2 front-right,
  # 3 front-left, 4 back-left. spin: +1 turns clockwise seen from above (about body +z, down),
  # so its drag torque on the body is -k_Q w^2 about body z.
  rotor_positions: [[-1, 1], [1, 1], [1, -1], [-1, -1]]   # signs of (x, y), times rotor_distance*sqrt(2)/2
  rotor_spin: [1, -1, 1, -1]
  # Aerodynamic drag on the air-relative velocity: F = -c1 v_rel - c2 |v_rel| v_rel.
  drag_linear: 0.012                 # N / (m/s)   (rotor induced drag dominates at low speed)
  drag_quadratic: 0.0048             # N / (m/s)^2 (0.5 rho Cd A, A about 0.008 m^2)
  rotational_drag: 2.0e-6            # N m / (rad/s)
gravity: 9.81                        # m/s^2
physics_rate: 1000                   # Hz; fixed-step RK4

# The closed autopilot: the seed's Table 1 gains, read as magnitudes (the paper's table prints them unsigned);
# signs are applied in sitl/controller.py so that every loop is stabilising.
autopilot:
  rate: 200                          # Hz
  position_p: 0.24                   # rad/m, body-frame (yaw-rotated) position error -> tilt
  position_d: 0.1                    # rad/(m/s), body-frame velocity damping
  roll_p: 0.01                       # N m/rad   (template order pitch, roll: 0.013 / 0.01)
  pitch_p: 0.013
  roll_i: 0.01                       # N m/(rad s)
  pitch_i: 0.01
  roll_d: 0.003                      # N m/(rad/s) on body rates (template: 0.002 / 0.003)
  pitch_d: 0.002
  yaw_p: 0.004                       # N m/rad
  yaw_d: 0.0012                      # N m/(rad/s)
  altitude_p: 0.8                    # N/m, thrust deviation around m g
  altitude_i: 0.1                    # N/(m s)
  altitude_d: 0.5                    # N/(m/s) on vertical velocity
  max_tilt: 0.35                     # rad, limit on the roll/pitch command
  attitude_integral_limit: 0.002     # N m, anti-windup clamp on the integral torque
  altitude_integral_limit: 0.15      # N, anti-windup clamp on the integral thrust
  min_thrust_fraction: 0.15          # of hover thrust, floor while flying (keeps attitude authority)
