"""The simulated vehicle (pure: advanced by explicit steps of simulated time).

World frame NED (gravity [0, 0, 9.81]), body FRD. Each step:
  normalised commands -> MotorMap.command_to_thrust -> first-order motor lag -> thrusts
  body wrench = M thrusts (M carries the rotor drag torque km, eq. 3) + scripted body wrenches
  world force = scripted world forces + wind; then hexa_offboard.dynamics RKMK4, then the ground.

The ground is the plane z = 0 (the vehicle's centre of mass, landing-gear height ignored). On it
the vehicle stands level on its gear: roll and pitch are held, yaw is held by friction, the
normal force cancels whatever pushes down and Coulomb friction (mu * normal force) resists
sliding. It lifts off as soon as the net world force points up. Reaching z = 0 from the air is a
touch-down: the vertical velocity is absorbed and the gear levels the vehicle, yaw kept.

Contact: `surfaces` (sim/config.Surface) are planes only the tool tip (body FRD `tool_tip`)
touches. With the tip at p_t = p + R r_t moving at v_t = R (v + omega x r_t), its penetration
d = (point - p_t) . n and rate dd = -v_t . n give a penalty normal force (Kelvin-Voigt, clamped
so a surface pushes and never pulls: Hunt & Crossley 1975 note the unclamped spring-damper pulls
at separation)
    F_n = max(0, k d + c dd)                       while d > 0
and Coulomb friction against the tip's sliding velocity u = v_t - (v_t . n) n,
    F_t = -mu F_n u / max(|u|, V_STICK)            (regularised below V_STICK: a viscous stick)
The world force F = F_n n + F_t acts at the tip: body wrench [r_t x R^T F; R^T F]. It is held
over the physics step (1 ms; k / m = 500 N/m / 1.5 kg gives omega dt = 0.02). The sum over the
surfaces, as a body wrench, is `contact_wrench` (the truth the service's observer is measured
against); events add, move and remove surfaces.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from hexa_offboard.airframe import Airframe
from hexa_offboard.dynamics import RigidBody, RigidBodyState
from hexa_offboard.motors import MotorMap
from hexa_offboard.se3 import rot_z
from sim.config import Event

GRAVITY_NED = (0.0, 0.0, 9.81)
_STILL = 1e-6  # m/s below which a sliding vehicle counts as stopped
V_STICK = 0.01  # m/s: tool-tip sliding speed below which Coulomb friction is regularised (viscous)


class Vehicle:
    def __init__(self, airframe: Airframe, motor_time_constant: float = 0.02, ground_friction: float = 0.6, events=(), surfaces=(), tool_tip=(0.0, 0.0, 0.0)):
        self.airframe = airframe
        self.n = airframe.n_rotors
        self.body = RigidBody(airframe.mass, airframe.inertia, GRAVITY_NED)
        self.motor_map = MotorMap.from_airframe(airframe)
        self.M = np.array(airframe.effectiveness)
        self.tau = float(motor_time_constant)
        self.mu = float(ground_friction)
        self.x = RigidBodyState.at_rest().flat()
        self.time = 0.0
        self.landed = True
        self.touchdowns = 0
        self.last_touchdown_speed = 0.0
        self.commands = np.full(self.n, np.nan)  # applied normalised commands (NaN = stopped)
        self.thrusts = np.zeros(self.n)  # actual rotor thrusts after the lag, N
        self._target = np.zeros(self.n)
        self.failed = np.zeros(self.n, dtype=bool)
        self.specific_force = np.array([0.0, 0.0, -GRAVITY_NED[2]])  # body FRD, what an IMU reads
        self._events = sorted(events, key=lambda e: e.at)
        self._next_event = 0
        self._active: list[Event] = []  # wrench/impulse/wind events in force
        self.surfaces = {sf.name: sf for sf in surfaces}
        self.tool_tip = np.array(tool_tip, dtype=float)
        self.contact_wrench = np.zeros(6)  # body [tau; f] the surfaces applied over the last step
        # body [tau; f] of everything but rotors and gravity over the last step: contact, scripted
        # wrenches, wind (its world force as a body force), the ground's force while landed: what
        # an external-wrench observer sees
        self.external_wrench = np.zeros(6)
        self.in_contact = False

    # -- inputs ---------------------------------------------------------------------------
    def set_commands(self, commands) -> None:
        """Normalised motor commands in [-1, 1] (NaN = motor stopped); held until changed."""
        c = np.asarray(commands, dtype=float)
        if c.shape != (self.n,):
            raise ValueError(f"expected {self.n} motor commands, got shape {c.shape}")
        self.commands = c.copy()
        self._target = np.asarray(self.motor_map.command_to_thrust(c), dtype=float)  # NaN (stop) -> 0 N
        self._target[self.failed] = 0.0

    def stop_motors(self) -> None:
        self.set_commands(np.full(self.n, np.nan))

    def fail_rotor(self, index: int) -> None:
        """0-based rotor index; a failed rotor produces no thrust and no drag torque."""
        self.failed[index] = True
        self._target[index] = 0.0
        self.thrusts[index] = 0.0

    # -- state ----------------------------------------------------------------------------
    @property
    def state(self) -> RigidBodyState:
        return RigidBodyState.from_flat(self.x)

    def velocity_world(self) -> np.ndarray:
        x = self.x
        return np.array(x[0:9]).reshape(3, 3) @ np.array(x[15:18])

    # -- stepping -------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        self._fire_events()
        if self.tau > 0.0:
            self.thrusts += (self._target - self.thrusts) * (1.0 - math.exp(-dt / self.tau))
        else:
            self.thrusts[:] = self._target
        rotors = self.M @ self.thrusts
        wrench = rotors
        force_world = np.zeros(3)
        if self._active:
            wrench, force_world = self._disturbances(wrench, force_world)
        if self.surfaces:
            self.contact_wrench = self._contact()
            self.in_contact = bool(np.any(self.contact_wrench != 0.0))
            wrench = wrench + self.contact_wrench
        ext = wrench - rotors
        if force_world.any():
            ext[3:] += np.array(self.x[0:9]).reshape(3, 3).T @ force_world
        self.external_wrench = ext
        V_before = self.velocity_world()
        if self.landed and not self._lifts_off(wrench, force_world):
            ground = self._slide(wrench, force_world, dt)
            # the ground's force is external too (its levelling torque is not modelled as a torque)
            self.external_wrench = ext + np.concatenate([np.zeros(3), np.array(self.x[0:9]).reshape(3, 3).T @ ground])
        else:
            self.landed = False
            self.x = self.body.step_flat(self.x, tuple(wrench.tolist()), dt, tuple(force_world.tolist()))
            if self.x[11] > 0.0:
                self._touch_down()
        self.time += dt
        a_world = (self.velocity_world() - V_before) / dt
        R = np.array(self.x[0:9]).reshape(3, 3)
        self.specific_force = R.T @ (a_world - np.array(GRAVITY_NED))

    def _fire_events(self) -> None:
        while self._next_event < len(self._events) and self._events[self._next_event].at <= self.time + 1e-12:
            ev = self._events[self._next_event]
            self._next_event += 1
            if ev.type == "rotor_failure":
                self.fail_rotor(ev.rotor - 1)
            elif ev.type == "surface_add":
                self.surfaces[ev.name] = ev.surface
            elif ev.type == "surface_move":
                old = self.surfaces.get(ev.name)  # sim/config checks it exists then; never raise here
                if old is not None:
                    self.surfaces[ev.name] = replace(old, point=ev.surface.point, normal=ev.surface.normal)
            elif ev.type == "surface_remove":
                self.surfaces.pop(ev.name, None)
                if not self.surfaces:
                    self.contact_wrench = np.zeros(6)
                    self.in_contact = False
            else:
                self._active.append(ev)
        self._active = [e for e in self._active if e.type == "wind" or self.time < e.at + e.duration - 1e-12]

    def _contact(self) -> np.ndarray:
        """The surfaces' body wrench [tau; f] on the tool tip at the current state (module doc)."""
        x = self.x
        R = np.array(x[0:9]).reshape(3, 3)
        omega, v = np.array(x[12:15]), np.array(x[15:18])
        r = self.tool_tip
        p_t = np.array(x[9:12]) + R @ r
        v_t = R @ (v + np.cross(omega, r))
        F = np.zeros(3)
        for sf in self.surfaces.values():
            n = np.array(sf.normal)
            d = float((np.array(sf.point) - p_t) @ n)
            if d <= 0.0:
                continue
            vn = float(v_t @ n)
            fn = max(0.0, sf.stiffness * d - sf.damping * vn)
            u = v_t - vn * n
            F += fn * n - sf.friction * fn * u / max(float(np.linalg.norm(u)), V_STICK)
        if not F.any():
            return np.zeros(6)
        fb = R.T @ F
        return np.concatenate([np.cross(r, fb), fb])

    def _disturbances(self, wrench, force_world):
        R = np.array(self.x[0:9]).reshape(3, 3)
        wrench = wrench.copy()
        for ev in self._active:
            if ev.type == "wind":
                force_world = force_world + np.array(ev.force) + ev.drag * (np.array(ev.velocity) - self.velocity_world())
            elif ev.frame == "body":
                wrench[:3] += ev.torque
                wrench[3:] += ev.force
            else:
                wrench[:3] += R.T @ np.array(ev.torque)
                force_world = force_world + np.array(ev.force)
        return wrench, force_world

    def _net_world_force(self, wrench, force_world) -> np.ndarray:
        R = np.array(self.x[0:9]).reshape(3, 3)
        return R @ wrench[3:] + force_world + self.airframe.mass * np.array(GRAVITY_NED)

    def _lifts_off(self, wrench, force_world) -> bool:
        return self._net_world_force(wrench, force_world)[2] < 0.0

    def _slide(self, wrench, force_world, dt: float) -> None:
        """On the ground: level, no vertical motion, Coulomb friction on the horizontal motion."""
        F = self._net_world_force(wrench, force_world)
        normal = F[2]
        m = self.airframe.mass
        x = self.x
        R = np.array(x[0:9]).reshape(3, 3)
        vh = (R @ np.array(x[15:18]))[:2]
        Fh = F[:2]
        speed = float(np.hypot(*vh))
        if speed < _STILL and float(np.hypot(*Fh)) <= self.mu * normal:
            vh_new = np.zeros(2)
        else:
            direction = vh / speed if speed >= _STILL else Fh / max(float(np.hypot(*Fh)), 1e-12)
            vh_new = vh + dt * (Fh - self.mu * normal * direction) / m
            if speed >= _STILL and float(vh_new @ vh) <= 0.0:
                vh_new = np.zeros(2)  # friction stops the slide, it does not reverse it
        p = np.array([x[9] + 0.5 * dt * (vh[0] + vh_new[0]), x[10] + 0.5 * dt * (vh[1] + vh_new[1]), 0.0])
        R_level = rot_z(math.atan2(R[1, 0], R[0, 0]))
        v_body = R_level.T @ np.array([vh_new[0], vh_new[1], 0.0])
        self.x = tuple(R_level.ravel().tolist() + p.tolist() + [0.0, 0.0, 0.0] + v_body.tolist())
        # the ground's force on the vehicle (world): what holds it at z = 0 and what friction did
        return np.array([m * (vh_new[0] - vh[0]) / dt - Fh[0], m * (vh_new[1] - vh[1]) / dt - Fh[1], -normal])

    def _touch_down(self) -> None:
        x = self.x
        R = np.array(x[0:9]).reshape(3, 3)
        V = R @ np.array(x[15:18])
        self.last_touchdown_speed = float(max(V[2], 0.0))
        self.touchdowns += 1
        self.landed = True
        R_level = rot_z(math.atan2(R[1, 0], R[0, 0]))
        v_body = R_level.T @ np.array([V[0], V[1], 0.0])
        self.x = tuple(R_level.ravel().tolist() + [x[9], x[10], 0.0] + [0.0, 0.0, 0.0] + v_body.tolist())
