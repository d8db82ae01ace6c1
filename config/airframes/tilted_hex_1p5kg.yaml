# A realistic fully-actuated tilted hexarotor: 1.5 kg, 0.25 m arms, 7-inch reversible propellers
# on bidirectional ("3D") ESCs giving +-12 N each. With alpha = 45 deg the smallest force it can
# produce at zero torque in any body direction is about 22.8 N, so it hovers at any orientation
# with a margin of about 1.55 (check with: hexa-offboard design --airframe this-file).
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
  thrust_max: 12.0               # N
  thrust_min: -12.0              # N (reversible)
motor:
  model: signed_square           # thrust = thrust_max * u * |u|
  dead_band: 0.05                # |u| below this is sent as 0 (reversible ESCs misbehave near zero)
