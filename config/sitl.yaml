# Software-in-the-loop deployment: the simulator stands in for the vehicle and its flight
# controller. `hexa-offboard sim` reads `airframe` and `simulator` (docs/simulator.md);
# the service reads its own sections of this file.
airframe: airframes/tilted_hex_1p5kg.yaml   # relative to this file's folder

simulator:
  autopilot: px4-1.14           # the firmware it behaves like: px4-1.14 (default) | px4-1.13
                                # (docs/simulator.md); the service flies it with control.output
                                # attitude_thrust, the stock PX4 path with a safe fallback
  system_id: 1
  component_id: 1
  physics_rate: 1000            # Hz, rigid-body integration (RKMK4)
  # motor_time_constant: 0.05   # s, rotor-speed lag; default: the airframe's hardware.motor.time_constant
  ground_friction: 0.6          # Coulomb coefficient of the ground contact
  physics:                      # each effect on/off (docs/simulator.md "Physics"); the data is the airframe's hardware:
    rotor_drag: true            # H-force -k_h |T| v_inplane at every hub
    body_drag: true             # -1/2 rho |v| (Cd A) v per body axis
    inflow: true                # thrust loss T (1 - V_axial / V_pitch)
    rotor_inertia: true         # spin-up reaction -J_r dOmega/dt and gyroscopic -omega x h_r
    battery: true               # sag V = V_oc - I R, thrust ~ (V / V_ref)^2, state of charge
    ground_effect: false        # Cheeseman-Bennett; off: not validated for 45 deg tilted rotors
    crash: true                 # a touch-down past crash_limits stops the vehicle for good
    yaw_friction: true          # the gear turns on the ground once the yaw torque beats mu N r_gear
    air_density: 1.225          # kg/m^3 (ISA sea level)
    initial_charge: 1.0         # state of charge at start
    crash_limits: {vertical_speed: 3.0, horizontal_speed: 1.5, tilt_deg: 30.0}   # m/s, m/s, deg at touch-down
  status_interval: 5.0          # s between the one-line status prints
  pacing:
    mode: realtime              # realtime | lockstep
    speed: 1.0                  # realtime: simulated seconds per wall-clock second
    lockstep_step: 0.004        # lockstep: simulated seconds per datagram on lockstep_link
    lockstep_link: companion
  links:                        # like PX4 SITL's onboard and GCS MAVLink instances
    companion:
      bind: 127.0.0.1:14580
      send_to: 127.0.0.1:14540  # the service: udpin:127.0.0.1:14540
    gcs:
      bind: 127.0.0.1:18570
      send_to: 127.0.0.1:14550  # QGroundControl / MAVProxy / MAVSDK: PX4's ground-station rates
  # streams: the profile's (PX4's per link: docs/simulator.md "Streams"); e.g. {ATTITUDE: 0, ODOMETRY: 50}
  home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}   # the local origin on Earth (PX4 SITL's)
  params:                       # initial values of the parameters served over MAVLink (the
                                # airframe's CA_* come from the airframe; `hexa-offboard demo`
                                # loads the whole file `fc-setup --fc px4` writes instead)
    COM_OF_LOSS_T: 0.5          # s without setpoints before the offboard-loss failsafe (fc-setup's)
    COM_OBL_RC_ACT: 4           # then Land (PX4's default, Position, hovers for ever without RC)
    COM_DISARM_LAND: 2.0        # s on the ground in AUTO.LAND before disarming
    MPC_LAND_SPEED: 0.7         # m/s
  faults:                       # all seeded: the same seed gives the same losses and noise
    seed: 1
    rx: {loss: 0.0, latency: 0.0, jitter: 0.0}   # towards the simulator (s, simulated time)
    tx: {loss: 0.0, latency: 0.0, jitter: 0.0}   # from the simulator
    noise: {gyro: 0.0, accel: 0.0, attitude: 0.0, position: 0.0, velocity: 0.0}
  events: []                    # e.g. - {type: impulse, at: 10, force: [0, 3, 0], duration: 0.1}

# ---- the offboard service (hexa-offboard run / demo; every key in docs/service.md) ----
link:
  connection: udpin:127.0.0.1:14540   # the simulator's companion link sends here (loopback only)
  system_id: 1                  # ours: the companion computer is part of vehicle 1 ...
  component_id: 191             # ... as MAV_COMP_ID_ONBOARD_COMPUTER
  fc_system_id: 1               # the flight controller (null: the first autopilot heard)
  fc_component_id: 1
  fc_timeout_s: 10.0            # first heartbeat and telemetry must arrive within this
  heartbeat_timeout_s: 3.0      # heartbeats missing this long while flying: FC lost

telemetry:
  source: attitude_position     # ATTITUDE_QUATERNION + LOCAL_POSITION_NED, or: odometry
  rate_hz: 250                  # asked for with MAV_CMD_SET_MESSAGE_INTERVAL
  max_state_age_s: 0.05         # never command from an older state

control:
  rate_hz: 250
  gains:                        # for tilted_hex_1p5kg: about 10 rad/s attitude, 5 rad/s position, both ~1 damped
    kp1: [2.0, 2.0, 2.0]        # N m (rotational stiffness; diagonal of Kp1); more costs margin against the 50 ms rotors
    kp2: 40.0                   # N/m: stiff, because a sagging pack leaves ~4 % of the thrust short and nothing integrates
    kd: [0.4, 0.4, 0.55, 15.0, 15.0, 15.0]   # diagonal of Kd on [omega_e; v_e]
  output: attitude_thrust       # PX4 v1.14+: the reference attitude + a 3-D thrust_body; or motors
                                # (#139: PX4 <= 1.13 pass-through mixer, the ArduPilot Lua bridge)
  attitude_thrust:              # PX4's attitude gains and rate limits, as fc-setup writes them
    attitude_p: [6.5, 6.5, 2.8]         # MC_ROLL_P, MC_PITCH_P, MC_YAW_P (PX4's defaults)
    rate_max_deg_s: [360, 360, 300]     # MC_*RATE_MAX: the paper's reference turns at up to 280 deg/s
  # cpu_wake_latency_us: 0      # hold a PM QoS request while flying: less CPU a tick on cores with deep
                                # idle states, more power; needs root (docs/performance.md "Idle states")

handshake:
  auto_offboard: true           # the simulator only; keep both false on a real vehicle
  auto_arm: true

mission:
  takeoff: {height_m: 1.5, duration_s: 3.0}
  trajectory:
    type: paper                 # the paper's Section V reference, converted to NED
    duration_s: 16.0            # including the speed ramps at both ends
    ramp_s: 2.0
    radius_m: 1.0               # r_d (chosen: the paper leaves it open)
    omega_rad_s: 0.5            # w_d (chosen)
    attitude_scale: 0.05        # d(omega_D)/dt = scale * sin(t) [1, 2, 1], the paper's at 1. The demo's default
                                # (px4-1.14, attitude_thrust) cannot fly more on this airframe: PX4's allocator
                                # takes the A2807's reverse thrust (0.6 of forward) for a full one, and the
                                # reference's ever-growing rotation needs it (1.0 and 0.1 crash, 0.05 flies:
                                # docs/simulator.md "Physics"). Per-motor on px4-1.13 flies 1.0 (4.3 cm RMS).
  land: {speed_m_s: 0.5}

failsafe:
  telemetry_timeout_s: 0.5
  on_telemetry_loss: stop       # stop streaming (the FC's offboard-loss failsafe lands) | descend
  on_fc_lost: stop
  on_signal: land               # SIGINT/SIGTERM: land first | stop

logging:
  dir: logs
