# The Section V simulation of the paper (Rashad et al.): the geometric SE(3) controller tracking a
# circling, climbing, tumbling reference from a non-hovering start, with an impulse torque at 7 s.
# Values printed in the paper are marked (paper); values the paper leaves open are marked (chosen),
# with the reason. Run: hexa-offboard simulate --plots out/   (docs/simulate.md)

airframe: ../airframes/paper_hexarotor.yaml   # mass 0.6 kg, J = diag(0.5, 0.5, 2) kg m^2 (paper; not a physical
                                              # inertia: the airframe says inertia_check: off, loading it warns)
body_frame: FLU          # the paper's body axes (x forward, y left, z up); the airframe file is FRD
allocation: false        # false: the controller's wrench acts on the body unchanged, as in the
                         # paper's simulation; true: allocate it to the six rotors (thrust limits,
                         # motor model) and apply what the rotors produce
gravity: [0.0, 0.0, -9.81]   # m/s^2 in the world frame; z up as in the paper, g = 9.81 (paper)

gains:                   # (paper) Kp1 = 10 I3, kp2 = 3, Kd = diag(5, 5, 5, 2, 2, 2)
  kp1: 10.0
  kp2: 3.0
  kd: [5.0, 5.0, 5.0, 2.0, 2.0, 2.0]

trajectory:
  type: paper            # xi_D = [r cos wt, r sin wt, r sin wt + z_off], d(omega_D)/dt = [1, 2, 1] sin t
  r_d: 1.0               # m (chosen): a 1 m circle, the size of the vehicle's 0.5 m arms times two
  w_d: 0.5               # rad/s (chosen): 1.6 laps in 20 s; peak speed 0.71 m/s, peak acceleration 0.35 m/s^2
  z_off: 1.0             # m (chosen): the circle's mean height, 1 m above the start

initial_state:           # (chosen) non-hovering: away from the reference, tilted, moving and turning
  position: [0.0, 0.0, 0.0]              # m, world: 1.41 m from xi_D(0) = [1, 0, 1]
  roll_pitch_yaw_deg: [30.0, -20.0, 45.0]  # R = Rz(yaw) Ry(pitch) Rx(roll); R_D(0) = I
  velocity: [0.5, -0.5, 0.5]             # m/s, world frame
  angular_velocity: [0.5, -0.5, 0.3]     # rad/s, body frame

impulses:                # the disturbance at t = 7 s (paper); size and axis (chosen): 0.5 N m s
  - time: 7.0            # about roll and about pitch, a kick of 1 rad/s on each axis (J = 0.5):
    angular: [0.5, 0.5, 0.0]   # plain on Fig. 7-8, and the torque at the kick (6.4 N m) stays inside
    linear: [0.0, 0.0, 0.0]    # the airframe's 19 N m torque radius; N s, body frame

simulation:
  dt: 0.001              # s: controller period and integration step (chosen: 1 kHz)
  duration: 20.0         # s (paper's figures span 20 s)
  recovery_fraction: 0.01  # recovered once phi stays below max(phi before the impulse,
                           # this fraction of the peak phi after it) (docs/simulate.md)
