# A realistic fully-actuated tilted hexarotor: 1.5 kg, 0.25 m arms, alpha = 45 deg, six 7-inch
# propellers on 2807 motors and bidirectional ("3D") ESCs, a 4S LiPo.
#
# Propulsion: Flashhobby A2807 1800KV with a Gemfan 7040 (7 x 4 in) on 4S. Forward thrust is the
# manufacturer's published test table (throttle 40..100 %: 646, 793, 931, 1072, 1280, 1519,
# 1614 g at 12940..19206 rpm, 11.3..40.6 A, 16.52..15.68 V), as compiled from Flashhobby's
# data in github.com/xznhj8129/dreamland motordata.csv (not re-checked against the
# manufacturer's page from here). Thrust grows almost linearly with throttle and the line runs
# through the origin, so the table's [0, 0] point extends it below 40 % (hover is at ~22 %).
# Reverse thrust: the table has none; a propeller built for one direction turned backwards
# meets the air with its trailing edge and negative camber, so at the same |command| it gives
# less. ASSUMED 0.6 of forward (-9.5 N at -1) until a reverse run on a thrust stand replaces it.
#
# With these limits the smallest force it can produce at zero torque in any body direction is
# 18.0 N (limited by the weaker reverse thrust), so it hovers at any orientation with a margin of
# 1.22 (check with: hexa-offboard design --airframe this-file); with symmetric +-15.8 N it would be 2.04.
name: tilted-hex-1.5kg
mass: 1.5                        # kg, with battery
inertia: [0.021, 0.021, 0.038]   # kg m^2, body FRD principal axes
geometry:
  type: tilted_hexagon
  arm_length: 0.25               # m, centre to rotor hub
  alpha_deg: 45.0
  beta_deg: 0.0
  gamma: 0.016                   # m, drag-to-thrust ratio of a 7x4 propeller
  spin: [1, -1, 1, -1, 1, -1]    # sigma_i of eq. 3
  thrust_max: 15.83              # N: 1614 g at 100 % (table)
  thrust_min: -9.5               # N: 0.6 of forward (assumed, see above)
motor:
  model: table                   # [command, N]: the published forward rows, reverse = -0.6 x forward
  dead_band: 0.05                # |u| below this is sent as 0 (reversible ESCs misbehave near zero)
  table: [[-1.0, -9.50], [-0.9, -8.94], [-0.8, -7.53], [-0.7, -6.31], [-0.6, -5.48], [-0.5, -4.67], [-0.4, -3.80],
          [0.0, 0.0],
          [0.4, 6.34], [0.5, 7.78], [0.6, 9.13], [0.7, 10.51], [0.8, 12.55], [0.9, 14.90], [1.0, 15.83]]
hardware:                        # what the simulator's physics uses (sim/physics.py; docs/simulator.md "Physics")
  propeller:
    name: Gemfan 7040 (7 x 4 in)
    diameter: 0.1778             # m
    pitch: 0.1016                # m: 4 in per revolution; pitch speed at 100 % = 19206/60 * 0.1016 = 32.5 m/s
    thrust_coefficient: 3.757e-6 # N/(rad/s)^2: least squares T = k_T Omega^2 over the table's rows (+9 % at 40 %, -4 % at 100 %)
    inertia: 1.7e-5              # kg m^2, ESTIMATE: prop ~6 g as a tapered bar 0.7 m D^2 / 12 = 1.1e-5, bell ~22 g at 16 mm 0.6e-5
    h_force: 0.03                # s/m, rotor drag -k_h |T| v_inplane: 0.45 of the momentum bound 1/(2 v_i) = 0.066 at hover
  motor:
    name: Flashhobby A2807 1800KV
    kv: 1800                     # rpm/V: k_e = 60 / (2 pi Kv) = 5.3e-3 V s/rad
    time_constant: 0.05          # s, rotor speed: J_r / (k_e^2 / R + 2 k_Q Omega_hover) = 1.7e-5 / 3.3e-4 (docs/simulator.md)
    power_coefficient: 7.60e-8   # W/(rad/s)^3: least squares P_electrical = c_P Omega^3 over the table (within 3 %)
    table_source_voltage: 16.84  # V: the table's volts against amps are one line, V = 16.84 - 0.0285 I: a full 4S pack
    table_source_resistance: 0.0285  # ohm (the thrust at command u holds when the ESC sees that voltage)
  battery:                       # sized for the ~26 A hover (45 deg tilt costs cos 45 of the thrust): ~9 min to 80 %, peaks ~80 A = 16C
    name: 4S1P 5000 mAh LiPo (about 540 g)
    cells: 4
    capacity_mah: 5000
    internal_resistance: 0.016   # ohm: 4 cells x ~2.5 mOhm (DC, a fresh 50C pack) + ~6 mOhm of connector, leads and ESCs
    avionics_power: 8            # W: flight controller, companion computer, receiver
    cell_voltage: [[0.0, 3.30], [0.05, 3.61], [0.10, 3.69], [0.20, 3.73], [0.30, 3.77], [0.40, 3.80],   # [state of charge, V]:
                   [0.50, 3.84], [0.60, 3.87], [0.70, 3.95], [0.80, 4.02], [0.90, 4.11], [1.00, 4.20]]  # a typical LiPo at rest
  body:
    drag_area: [0.02, 0.02, 0.05]  # m^2, Cd A per body axis: ~0.02 m^2 frontal (battery, plates, 2 arms seen edge-on), ~0.05 plan; Cd ~1
    rotor_height: 0.12           # m, hubs above the ground standing level (the 45 deg discs reach 6.3 cm below their hubs)
    gear_radius: 0.15            # m, feet from the centre (yaw friction torque mu N r)
