# Software-in-the-loop deployment on ArduPilot: the simulator behaves like ArduCopter 4.5 with the
# 6-DoF scripting frame (FRAME_CLASS 16) and runs, in a real Lua 5.4, the very scripts
# `hexa-offboard fc-setup --fc ardupilot --config config/ardupilot_sitl.yaml` writes (the frame
# script and the per-motor bridge), with that command's parameter file loaded
# (docs/ardupilot.md, docs/simulator.md "ardupilot"). The service's sections are config/sitl.yaml's:
# the same airframe, gains and mission.
#   hexa-offboard demo --fc ardupilot
#   hexa-offboard sim --fc ardupilot          (this file) and: hexa-offboard run --config config/ardupilot_sitl.yaml
airframe: airframes/tilted_hex_1p5kg.yaml

simulator:
  autopilot: ardupilot
  ardupilot_scripts: fc-setup   # the SD card's APM/scripts: what fc-setup generates for this file (or a folder)
  airframe_params: true         # start from fc-setup's hexa_offboard.param for this airframe
  system_id: 1
  component_id: 1
  physics_rate: 1000
  motor_time_constant: 0.02
  ground_friction: 0.6
  status_interval: 5.0
  pacing:
    mode: realtime
    speed: 1.0
    lockstep_step: 0.004
    lockstep_link: companion
  links:                        # ArduPilot streams nothing but HEARTBEAT until asked (SRn_* are 0 for
    companion:                  # Copter): the service asks with SET_MESSAGE_INTERVAL
      bind: 127.0.0.1:14580
      send_to: 127.0.0.1:14540
    gcs:
      bind: 127.0.0.1:18570
      send_to: 127.0.0.1:14550  # a GCS asks with REQUEST_DATA_STREAM or SET_MESSAGE_INTERVAL
  params:
    FS_THR_ENABLE: 0            # the simulated vehicle has no RC receiver: with the RC failsafe on,
                                # ArduPilot refuses to arm ("PreArm: Throttle below Failsafe")
  faults:
    seed: 1
    rx: {loss: 0.0, latency: 0.0, jitter: 0.0}
    tx: {loss: 0.0, latency: 0.0, jitter: 0.0}
    noise: {gyro: 0.0, accel: 0.0, attitude: 0.0, position: 0.0, velocity: 0.0}
  events: []

# ---- the offboard service (as config/sitl.yaml; every key in docs/service.md) ----
link:
  connection: udpin:127.0.0.1:14540
  system_id: 1                  # the bridge takes #139 from 1/191 only (fc-setup writes it in)
  component_id: 191
  fc_system_id: 1
  fc_component_id: 1
  fc_timeout_s: 10.0
  heartbeat_timeout_s: 3.0

telemetry:
  source: attitude_position     # ATTITUDE_QUATERNION (in no ArduPilot stream group) + LOCAL_POSITION_NED
  rate_hz: 250                  # asked for with MAV_CMD_SET_MESSAGE_INTERVAL
  max_state_age_s: 0.05         # also the bridge's max_age_ms

control:
  rate_hz: 250                  # the bridge's output timeout: five control periods (20 ms)
  output: motors                # per-motor through the Lua bridge (attitude_thrust is refused on ArduPilot)
  gains:                        # config/sitl.yaml's, tuned on the simulator's physics (docs/simulator.md)
    kp1: [2.0, 2.0, 2.0]
    kp2: 40.0
    kd: [0.4, 0.4, 0.55, 15.0, 15.0, 15.0]
  actuator:
    message: set_actuator_control_target
    group: 0

handshake:
  auto_offboard: true           # the simulator only: GUIDED, arm and NAV_TAKEOFF by the service
  auto_arm: true

mission:
  takeoff: {height_m: 1.5, duration_s: 3.0}   # ArduPilot's NAV_TAKEOFF climbs to 1.5 m; the mission's
                                              # own take-off phase then lasts 1 s (the last few cm)
  trajectory:
    type: paper
    duration_s: 16.0
    ramp_s: 2.0
    radius_m: 1.0
    omega_rad_s: 0.5
    attitude_scale: 1.0
  land: {speed_m_s: 0.5}

failsafe:
  telemetry_timeout_s: 0.5
  on_telemetry_loss: stop       # the bridge hands back to LAND 100 ms after the last accepted packet
  on_fc_lost: stop
  on_signal: land
  handover: land                # stopping while flying: ArduPilot LAND (mode 9)

logging:
  dir: logs
