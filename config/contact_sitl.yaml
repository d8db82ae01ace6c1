# The contact mission (docs/interaction.md): the 1.5 kg tilted hexarotor pushes a tool on a wall
# tilted 30 deg from vertical with a 2 N normal force, holding a 30 deg nose-down attitude so the
# tool stays square to the wall. `hexa-offboard demo --mission contact` flies it in lockstep and
# measures it against the simulator's truth; `hexa-offboard sim --config config/contact_sitl.yaml`
# and `hexa-offboard run --config config/contact_sitl.yaml` fly it as two processes.
#
# It flies px4-1.13 with per-motor commands (#139): the wrench observer needs the torque the
# rotors apply, which on PX4 v1.14's attitude + thrust path PX4's own rate loop decides (and
# integrates the tool's moment into its rate integrator unseen). docs/interaction.md says more.
airframe: airframes/tilted_hex_1p5kg.yaml

simulator:
  autopilot: px4-1.13
  physics_rate: 1000
  # motor_time_constant: the airframe's hardware.motor.time_constant (0.05 s: the A2807's rotor lag)
  pacing: {mode: realtime, speed: 1.0, lockstep_step: 0.004, lockstep_link: companion}
  links:
    companion: {bind: 127.0.0.1:14580, send_to: 127.0.0.1:14540}
    gcs: {bind: 127.0.0.1:18570, send_to: 127.0.0.1:14550, streams: {ATTITUDE_QUATERNION: 10, LOCAL_POSITION_NED: 5, ODOMETRY: 0, HIGHRES_IMU: 0}}
  tool_tip: [0.45, 0.0, 0.0]    # m, body FRD: a 0.45 m probe along the nose, beyond the propellers (0.34 m)
  surfaces:
    # 2 m north of the take-off point at the flight height; its face looks south and 30 deg up. It is
    # an infinite plane: it meets the ground 2 - 1.5 tan 30 = 1.13 m north, clear of the tool on the
    # ground (0.45 m north); a wall 1.2 m away would hold the parked tool inside it
    # (normal = -cos 30 north, -sin 30 down in NED). 500 N/m and 25 N s/m: a probe with a
    # compliant (rubber) tip against a rigid wall, damping ratio c / (2 sqrt(k m)) = 0.46 on
    # the 1.5 kg vehicle; 0.3: rubber on painted concrete, dry (a low value).
    - {name: wall, point: [2.0, 0.0, -1.5], normal: [-0.8660254, 0.0, -0.5], stiffness: 500, damping: 25, friction: 0.3}
  params: {COM_OF_LOSS_T: 0.5}
  events: []                    # e.g. - {type: surface_remove, at: 16, name: wall}

link:
  connection: udpin:127.0.0.1:14540
  fc_timeout_s: 10.0

telemetry:
  rate_hz: 250
  max_state_age_s: 0.05

control:
  rate_hz: 250
  gains:
    kp1: [2.0, 2.0, 2.0]
    kp2: 40.0                   # N/m and N s/m: config/sitl.yaml's, retuned for the simulator's physics
    kd: [0.4, 0.4, 0.55, 15.0, 15.0, 15.0]
  output: motors                # #139 (px4-1.13): the rotors' wrench is what the service allocates
  interaction:
    tool_tip_m: [0.45, 0.0, 0.0]        # the same probe (the service's knowledge of it)
    observer_bandwidth_rad_s: 25        # time constant 40 ms
    motor_time_constant_s: 0.05         # the rotors' lag: the airframe's hardware.motor.time_constant
    admittance_damping_n_s_m: 18        # with kp2 40 N/m: the residual force decays at kp2 / D_a = 2.2 /s (6 N s/m, 6.7 /s, rang at the 50 ms rotors: 0.58 N RMS)
    approach_speed_m_s: 0.05
    force_ramp_s: 1.0
    force_limit_n: 5.0
    torque_limit_nm: 1.5                # 2 N at 0.45 m is 0.9 N m
    detect_n: 0.5
    detect_s: 0.02
    lost_n: 0.4
    lost_s: 0.04
    retreat_s: 1.5
    max_travel_m: 0.5

handshake: {auto_offboard: true, auto_arm: true}

mission:
  takeoff: {height_m: 1.5, duration_s: 3.0}
  trajectory:
    type: contact
    surface_point_m: [2.0, 0.0, -1.5]   # the simulator's wall, from the take-off point
    surface_normal: [-0.8660254, 0.0, -0.5]
    attitude_deg: [0.0, -30.0, 0.0]     # nose 30 deg down: the probe square to the wall
    standoff_m: 0.15
    transit_s: 4.0
    force_n: 2.0
    hold_s: 5.0
    retract_s: 3.0
  land: {speed_m_s: 0.5}

failsafe:
  telemetry_timeout_s: 0.5

logging:
  dir: logs
  status_interval_s: 5
