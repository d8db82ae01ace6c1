# A real vehicle: a companion computer wired to a PX4 flight controller. Copy this file, adapt
# it, and run `hexa-offboard check --config FILE` before every flight; then
# `hexa-offboard run --config FILE`. Every key is in docs/service.md.
#
# Which flight controllers take per-motor commands over MAVLink (docs/service.md, table):
#   PX4 <= v1.13   SET_ACTUATOR_CONTROL_TARGET (#139) in OFFBOARD: control.actuator.message
#                  set_actuator_control_target, with a mixer that maps the group's controls
#                  straight to the motors.
#   PX4 v1.13+     MAV_CMD_DO_SET_ACTUATOR (187): message do_set_actuator, and map the motor
#                  outputs to the functions "Offboard Actuator Set 1..6" (PWM_MAIN_FUNCn /
#                  the Actuators page of QGroundControl). #139 is gone from PX4's MAVLink
#                  receiver from v1.14 on. DO_SET_ACTUATOR is a command, not a stream: expect a
#                  COMMAND_ACK for each and check the link can carry control.rate_hz of them.
#                  PX4 recommends direct actuator control over its ROS 2 bridge (uXRCE-DDS:
#                  OffboardControlMode.direct_actuator + ActuatorMotors) instead of MAVLink.
#   ArduPilot      neither message: use the scripted 6-DoF frame (FRAME_CLASS 16, Lua
#                  Motors_6DoF) or a Lua script that receives MAVLink and drives the outputs.
#
# On the flight controller (PX4): a MAVLink instance on the companion's port (MAV_1_CONFIG =
# TELEM2, MAV_1_MODE = Onboard, SER_TEL2_BAUD = 921600), COM_OF_LOSS_T (offboard loss timeout,
# 1 s) and COM_OBL_RC_ACT / COM_OBL_ACT (what happens then: land), COM_RC_OVERRIDE so the pilot
# can take over with the sticks, reversible ESCs configured for 3D mode (DSHOT_3D_ENABLE), and
# the rotor geometry of the airframe below in CA_ROTORn_P* / CA_ROTORn_A*.

airframe: airframes/tilted_hex_1p5kg.yaml   # relative to this file; motor order = output order

link:
  connection: /dev/ttyTHS1,921600   # serial: the companion's UART to TELEM2 (raw termios, no pyserial)
  # connection: udpin:192.168.1.10:14540   # or UDP: bind to the interface facing the FC, not 0.0.0.0
  system_id: 1                      # the vehicle's system id: the companion is part of it ...
  component_id: 191                 # ... as MAV_COMP_ID_ONBOARD_COMPUTER
  fc_system_id: 1                   # MAV_SYS_ID of the flight controller
  fc_component_id: 1
  fc_timeout_s: 30.0                # the flight controller may still be booting
  heartbeat_timeout_s: 3.0

telemetry:
  source: attitude_position         # ATTITUDE_QUATERNION + LOCAL_POSITION_NED; or odometry (#331)
  rate_hz: 250                      # PX4's onboard defaults are ~50 / 30 Hz: the service asks for more
  max_state_age_s: 0.05

control:
  rate_hz: 250
  gains:                            # tune for your vehicle; these suit the 1.5 kg tilted hexarotor
    kp1: [2.0, 2.0, 2.0]
    kp2: 13.5
    kd: [0.4, 0.4, 0.55, 9.0, 9.0, 9.0]
  actuator:
    message: do_set_actuator        # PX4 v1.13+; set_actuator_control_target for PX4 <= v1.13
    set_index: 0                    # param 7: actuators 1-6 = Offboard Actuator Set 1-6

handshake:
  auto_offboard: false              # the pilot switches to OFFBOARD on the RC ...
  auto_arm: false                   # ... and arms; the service streams setpoints so PX4 allows it
  disarm_when_done: false

mission:
  takeoff: {height_m: 1.0, duration_s: 4.0}
  trajectory:
    type: hover                     # start gently; then waypoints, then the paper's reference
    duration_s: 20.0
  land: {speed_m_s: 0.4}

failsafe:
  telemetry_timeout_s: 0.3          # no telemetry this long: stop streaming, PX4's failsafe lands
  on_telemetry_loss: stop
  on_fc_lost: stop                  # without heartbeats a pilot takeover cannot be seen: never descend blind
  on_signal: land                   # systemctl stop: land first (a second signal stops streaming)
  land_timeout_s: 30.0

logging:
  dir: /var/log/hexa-offboard       # one folder per run: flight.csv, flight.tlog, events.log, summary.json
