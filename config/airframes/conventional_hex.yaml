# A conventional hexarotor (untilted rotors). NOT fully actuated (rank 4): the controller refuses it,
# the design tool reports on it for comparison.
name: conventional-hex
mass: 1.5
inertia: [0.021, 0.021, 0.038]
rotors:
  - {position: [0.25, 0.0, 0.0],      axis: [0, 0, -1], km:  0.016, thrust_max: 12.0, thrust_min: 0.0}
  - {position: [0.125, -0.2165, 0.0], axis: [0, 0, -1], km: -0.016, thrust_max: 12.0, thrust_min: 0.0}
  - {position: [-0.125, -0.2165, 0.0],axis: [0, 0, -1], km:  0.016, thrust_max: 12.0, thrust_min: 0.0}
  - {position: [-0.25, 0.0, 0.0],     axis: [0, 0, -1], km: -0.016, thrust_max: 12.0, thrust_min: 0.0}
  - {position: [-0.125, 0.2165, 0.0], axis: [0, 0, -1], km:  0.016, thrust_max: 12.0, thrust_min: 0.0}
  - {position: [0.125, 0.2165, 0.0],  axis: [0, 0, -1], km: -0.016, thrust_max: 12.0, thrust_min: 0.0}
