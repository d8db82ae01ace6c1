# The omnidirectional hexarotor of the paper (Rashad et al.), as simulated in Section V.
# Geometry: the paper's parametrisation (eq. 1-2, 6-7), given in the paper's z-up body frame and
# converted to body FRD by the loader. Values the paper leaves open are marked "chosen".
name: paper-hexarotor
mass: 0.6                 # kg (Section V)
inertia: [0.5, 0.5, 2.0]  # kg m^2, diagonal (Section V)
inertia_check: off        # the paper's values are not physical: Jzz = 2 > Jxx + Jyy = 1 (docs/paper-notes.md)
geometry:
  type: tilted_hexagon
  arm_length: 0.5         # m (chosen: the paper's simulation does not give L)
  alpha_deg: 45.0         # axial tilt: our verified c_F = 0.5 optimum (docs/paper-notes.md; the paper prints 47.7)
  beta_deg: 0.0
  gamma: 0.0              # drag-to-thrust ratio (m); neglected as in the paper's design
  spin: [1, -1, 1, -1, 1, -1]
  thrust_max: 20.0        # N per rotor (chosen: the Section V reference needs up to 13.8 N m, T_min = 1.897 L thrust_max = 19 N m), reversible
  thrust_min: -20.0
