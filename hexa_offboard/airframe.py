"""Airframes: rotors -> effectiveness matrix M (paper eq. 1-5), from the paper or from YAML.

All geometry is stored in the body FRD frame (x forward, y right, z down), like PX4's
`CA_ROTORn_P*` / `CA_ROTORn_A*`. The paper writes its hexarotor with z up (x forward, y left,
z up); `tilted_hexagon_rotors` converts that once with FLU_TO_FRD, a rotation by pi about x, so
cross products, F_min and T_min are unchanged by the conversion.

Wrench rows are [tau; f] (eq. 5): M[:, i] = [r_i x u_i + km_i u_i; u_i], where km_i = gamma *
sigma_i is the signed drag-to-thrust ratio of eq. 3 (drag torque = km_i * lambda_i * u_i).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from hexa_offboard.errors import AirframeError
from hexa_offboard.geometry import effectiveness_matrix, matrix_rank
from hexa_offboard.se3 import rot_x, rot_y, rot_z
from hexa_offboard.yamlcheck import Section

FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])

# Spin directions sigma_i the paper leaves open; alternating, as on a conventional hexarotor.
DEFAULT_SPINS = (1, -1, 1, -1, 1, -1)


@dataclass(frozen=True)
class Rotor:
    position: tuple[float, float, float]  # m, body FRD
    axis: tuple[float, float, float]  # unit thrust direction for positive thrust, body FRD
    km: float = 0.0  # signed drag-to-thrust ratio gamma*sigma (m): drag torque = km*thrust*axis
    thrust_min: float = -1.0  # N (negative for reversible propellers)
    thrust_max: float = 1.0  # N


@dataclass(frozen=True, eq=False)
class Airframe:
    name: str
    mass: float  # kg
    inertia: np.ndarray  # 3x3, kg m^2, body FRD, about the centre of mass
    rotors: tuple[Rotor, ...]
    source: str = "<code>"
    motor_config: dict | None = field(default=None)  # raw `motor:` section, read by motors.py
    hardware_config: dict | None = field(default=None)  # raw `hardware:` section, read by sim/physics.py

    @cached_property
    def effectiveness(self) -> np.ndarray:
        """M (6 x N): wrench [tau; f] in body FRD = M @ thrusts."""
        return effectiveness_matrix(self.rotors)

    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    @cached_property
    def thrust_min(self) -> np.ndarray:
        return np.array([r.thrust_min for r in self.rotors])

    @cached_property
    def thrust_max(self) -> np.ndarray:
        return np.array([r.thrust_max for r in self.rotors])

    @cached_property
    def rank(self) -> int:
        return matrix_rank(self.effectiveness)

    @property
    def fully_actuated(self) -> bool:
        return self.rank == 6

    def require_fully_actuated(self) -> "Airframe":
        """Return self, or raise AirframeError explaining why it cannot be controlled in 6-DoF."""
        if self.n_rotors < 6:
            raise AirframeError(
                f"airframe '{self.name}' has {self.n_rotors} rotors; a fully-actuated vehicle needs at least 6",
                source=self.source,
            )
        if self.rank < 6:
            raise AirframeError(
                f"airframe '{self.name}' is not fully actuated: its effectiveness matrix has rank "
                f"{self.rank} < 6, so some force/torque directions cannot be produced "
                "(a conventional hexarotor with untilted rotors is the classic case); "
                "tilt the rotors (alpha/beta) or fix the rotor axes",
                source=self.source,
            )
        return self


def tilted_hexagon_axes_flu(alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Paper eq. 1-2, 6-7 in the paper's z-up body frame: positions r_i / L and axes u_i (6 x 3)."""
    r = np.empty((6, 3))
    u = np.empty((6, 3))
    e1, e3 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    for k in range(6):
        sign = 1.0 if k % 2 == 0 else -1.0  # alpha_1 = -alpha_2 = alpha_3 = ...
        Rz = rot_z(k * math.pi / 3.0)
        r[k] = Rz @ e1
        u[k] = Rz @ rot_x(sign * alpha) @ rot_y(sign * beta) @ e3
    return r, u


def tilted_hexagon_rotors(
    arm_length: float,
    alpha: float,
    beta: float,
    gamma: float = 0.0,
    spins=DEFAULT_SPINS,
    thrust_max: float = 1.0,
    thrust_min: float | None = None,
) -> tuple[Rotor, ...]:
    """The paper's hexarotor (angles in radians), converted to body FRD."""
    if thrust_min is None:
        thrust_min = -thrust_max
    r, u = tilted_hexagon_axes_flu(alpha, beta)
    rotors = []
    for k in range(6):
        rotors.append(
            Rotor(
                position=tuple(FLU_TO_FRD @ (arm_length * r[k])),
                axis=tuple(FLU_TO_FRD @ u[k]),
                km=float(gamma * spins[k]),
                thrust_min=float(thrust_min),
                thrust_max=float(thrust_max),
            )
        )
    return tuple(rotors)


def paper_hexarotor(
    arm_length=1.0, alpha_deg=54.7356, beta_deg=0.0, gamma=0.0, thrust_max=1.0, mass=0.6, inertia=(0.5, 0.5, 2.0)
) -> Airframe:
    """Convenience constructor for the paper's vehicle (Section V mass and inertia)."""
    rotors = tilted_hexagon_rotors(arm_length, math.radians(alpha_deg), math.radians(beta_deg), gamma, thrust_max=thrust_max)
    return Airframe("paper-hexarotor", float(mass), np.diag(np.asarray(inertia, dtype=float)), rotors)


# --------------------------------------------------------------------------------- YAML


def load_airframe(path: str) -> Airframe:
    """Read an airframe YAML (see config/airframes/*.yaml); ConfigError on any bad value."""
    return airframe_from_section(Section.load(path))


def airframe_from_section(sec: Section) -> Airframe:
    name = sec.string("name", os.path.splitext(os.path.basename(sec.source))[0])
    mass = sec.number("mass", gt=0.0)
    inertia = np.array(sec.matrix3("inertia"))
    if not np.allclose(inertia, inertia.T, atol=1e-12):
        raise sec.error("inertia", "must be symmetric")
    if np.any(np.linalg.eigvalsh(inertia) <= 0.0):
        raise sec.error("inertia", "must be positive definite")
    check_inertia_physical(sec, inertia, sec.boolean("inertia_check", True))
    has_geometry, has_rotors = sec.has("geometry"), sec.has("rotors")
    if has_geometry == has_rotors:
        raise sec.error(None, "give exactly one of 'geometry' (the paper's tilted hexagon) or 'rotors' (a list)")
    if has_geometry:
        rotors = _rotors_from_geometry(sec.section("geometry"))
    else:
        rotors = tuple(_rotor_from_section(r) for r in sec.list_of_sections("rotors"))
        if not rotors:
            raise sec.error("rotors", "the list is empty")
    motor = sec.raw("motor", None)
    if motor is not None and not isinstance(motor, dict):
        raise sec.error("motor", "expected a mapping")
    hardware = sec.raw("hardware", None)
    if hardware is not None and not isinstance(hardware, dict):
        raise sec.error("hardware", "expected a mapping")
    sec.finish()
    return Airframe(name, mass, inertia, rotors, source=sec.source, motor_config=motor, hardware_config=hardware)


class InertiaWarning(UserWarning):
    """An airframe file switched the physical-inertia check off (`inertia_check: off`)."""


def inertia_violation(J) -> str | None:
    """Why a symmetric positive-definite J cannot be a rigid body's inertia, or None.

    The principal moments of any mass distribution satisfy the triangle inequalities
    J1 + J2 >= J3 (and cyclically): J1 + J2 - J3 = 2 * integral of z^2 dm >= 0 in principal
    axes. Only the largest moment can violate it, so one comparison suffices; a flat plate is
    the equality case, allowed to rounding."""
    p = np.sort(np.linalg.eigvalsh(np.asarray(J, dtype=float)))
    if p[0] + p[1] < p[2] * (1.0 - 1e-9):
        return (f"principal moments {p[0]:g}, {p[1]:g}, {p[2]:g} kg m^2 violate the triangle inequality "
                f"{p[0]:g} + {p[1]:g} >= {p[2]:g}: no mass distribution has this inertia")
    return None


def check_inertia_physical(sec: Section, J, check: bool) -> None:
    """ConfigError naming the file and `inertia` for a non-physical inertia; with
    `inertia_check: off` a warning instead (the paper's diag(0.5, 0.5, 2) needs it)."""
    reason = inertia_violation(J)
    if reason is None:
        return
    if check:
        raise sec.error("inertia", reason + " (to use it anyway, e.g. to reproduce a paper, set inertia_check: off)")
    warnings.warn(f"{sec.source}: inertia: {reason}; accepted because inertia_check is off", InertiaWarning, stacklevel=3)


def _thrust_limits(sec: Section) -> tuple[float, float]:
    tmax = sec.number("thrust_max", gt=0.0)
    tmin = sec.number("thrust_min", -tmax, le=0.0)
    return tmin, tmax


def _rotors_from_geometry(g: Section) -> tuple[Rotor, ...]:
    g.string("type", "tilted_hexagon", choices=("tilted_hexagon",))
    L = g.number("arm_length", gt=0.0)
    alpha = g.number("alpha_deg", ge=0.0, le=90.0)
    beta = g.number("beta_deg", 0.0, ge=0.0, le=90.0)
    gamma = g.number("gamma", 0.0, ge=0.0)
    spins = g.vector("spin", 6, list(DEFAULT_SPINS))
    if any(s not in (-1.0, 1.0) for s in spins):
        raise g.error("spin", "each spin direction must be 1 or -1")
    tmin, tmax = _thrust_limits(g)
    g.finish()
    return tilted_hexagon_rotors(L, math.radians(alpha), math.radians(beta), gamma, spins, tmax, tmin)


def _rotor_from_section(r: Section) -> Rotor:
    pos = r.vector("position", 3)
    axis = np.array(r.vector("axis", 3))
    n = float(np.linalg.norm(axis))
    if n < 1e-9:
        raise r.error("axis", "must not be the zero vector")
    km = r.number("km", 0.0)
    tmin, tmax = _thrust_limits(r)
    r.finish()
    return Rotor(tuple(pos), tuple(axis / n), km, tmin, tmax)
