"""The controller of hexa_offboard.control written the obvious way: one numpy line per equation.

It is the baseline the fast path is benchmarked against (bench/bench_control.py) and checked
against to 1e-12 (tests/test_control.py). `proportional_sign=-1` gives the paper's printed eq. 43.
"""

from __future__ import annotations

import numpy as np

from hexa_offboard.se3 import Ad, ad, inv_pose, make_pose, skew_part, spatial_inertia, vee


def evaluate(gains, mass, inertia, gravity, state, ref, proportional_sign: float = 1.0):
    """(W, phi_rot, phi_trans, T_e) by eq. 31-44 with numpy matrices."""
    H_B = make_pose(state.R, state.p)
    H_e = inv_pose(ref.pose) @ H_B  # (31)
    R_e, xi_e = H_e[:3, :3], H_e[:3, 3]
    Ad_einv = Ad(inv_pose(H_e))
    T_B = np.concatenate([state.omega, state.v])
    T_e = T_B - Ad_einv @ ref.twist  # (35)
    I6 = spatial_inertia(mass, inertia)
    W_g = np.concatenate([np.zeros(3), mass * state.R.T @ np.asarray(gravity, dtype=float)])  # (21)
    W_ff = -W_g - ad(T_B).T @ I6 @ T_B + I6 @ (Ad_einv @ ref.twist_dot - ad(T_e) @ Ad_einv @ ref.twist)  # (42)
    K = gains.kp1
    W_p = -np.concatenate([vee(skew_part(K @ R_e)), proportional_sign * gains.kp2 * R_e.T @ xi_e])  # (43)
    W_d = -gains.kd @ T_e  # (44)
    phi_rot = 0.5 * np.trace(K @ (np.eye(3) - R_e))  # (36)
    phi_trans = 0.5 * gains.kp2 * float(xi_e @ xi_e)
    return W_ff + W_p + W_d, phi_rot, phi_trans, T_e
