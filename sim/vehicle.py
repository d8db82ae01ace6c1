"""The simulated vehicle (pure: advanced by explicit steps of simulated time).

World frame NED (gravity [0, 0, 9.81]), body FRD. Each step of length h, in this order:

1. events fire (rotor failures, wrenches, wind, surfaces added, moved, removed);
2. rotors: the commands (held since `set_commands`) give target thrusts through
   MotorMap.command_to_thrust, hence target rotor speeds Omega* = sign(T) sqrt(|T| / k), scaled
   by V / V_table when the battery is simulated (thrust ~ V^2 at a fixed command; V_table: what
   the ESC saw when the thrust table was measured, V_oc,table - R_table I_motor); each rotor
   speed follows a first-order lag with `motor_time_constant`, integrated exactly for the
   held target, and the thrust applied over the step is the exact step mean of k Omega |Omega|
   (sim.physics.lag_step): the lag is on rotor speed, the thrust is its square;
3. aerodynamics from the state at the start of the step (air velocity = the vehicle's minus
   the wind events' velocity): thrust loss with axial inflow, ground effect, rotor drag
   (H-force) at every hub, body drag;
4. the body wrench: M thrusts (M carries the rotor drag torque km, eq. 3), rotor drag forces
   and their moments, rotor inertia (spin-up reaction -J_r dOmega/dt s_i and gyroscopic
   -omega x h_r), scripted disturbances, the surfaces' contact wrench (from the state at the
   start of the step, below); then hexa_offboard.dynamics RKMK4 with the wrench held over the
   step;
5. the ground; then the battery draws the step's power.

Which of 3-5 run is `physics` (sim.physics.PhysicsConfig; the default is `ideal()`: none).

The ground is the plane z = 0 (the vehicle's centre of mass, landing-gear height ignored). On it
the vehicle stands level on its gear: roll and pitch are held, yaw is held by friction (or, with
`yaw_friction`, turns once the yaw torque beats mu N r_gear), the normal force cancels whatever
pushes down and Coulomb friction (mu * normal force) resists sliding. It lifts off as soon as the
net world force points up. Reaching z = 0 from the air is a touch-down: the vertical velocity is
absorbed and the gear levels the vehicle, yaw kept -- unless `crash` is on and the touch-down
speed or attitude is past `crash_limits`: then the vehicle has crashed, it stays where it hit,
its motors stop for good, and `crash` records what happened.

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
from dataclasses import dataclass, replace

import numpy as np

from hexa_offboard.airframe import Airframe
from hexa_offboard.dynamics import RigidBody, RigidBodyState
from hexa_offboard.motors import MotorMap
from hexa_offboard.se3 import rot_z
from sim.config import Event
from sim.physics import Battery, Inflow, PhysicsConfig, body_drag_force, ground_effect_factor, lag_step

GRAVITY_NED = (0.0, 0.0, 9.81)
_STILL = 1e-6  # m/s (rad/s) below which a sliding (turning) vehicle counts as stopped
_NOMINAL_PACK_V = 16.0  # what the battery attributes say when the battery is not simulated: a 4S pack
NO_WRENCH = np.zeros(6)  # the contact or external wrench while there is none: shared, so read-only
NO_WRENCH.flags.writeable = False
V_STICK = 0.01  # m/s: tool-tip sliding speed below which Coulomb friction is regularised (viscous)


@dataclass(frozen=True)
class Crash:
    """A touch-down past the crash limits."""

    time: float  # s, simulated
    vertical_speed: float  # m/s, down
    horizontal_speed: float  # m/s
    tilt_deg: float  # angle between the body z axis and the vertical
    reasons: tuple  # which limits were exceeded: "vertical_speed", "horizontal_speed", "tilt"
    position: tuple  # NED, m

    def as_dict(self) -> dict:
        return {
            "time": self.time, "vertical_speed": self.vertical_speed, "horizontal_speed": self.horizontal_speed,
            "tilt_deg": self.tilt_deg, "reasons": list(self.reasons), "position": list(self.position),
        }

    def describe(self) -> str:
        return (f"crashed at t={self.time:.2f}s: touch-down {self.vertical_speed:.2f} m/s down, "
                f"{self.horizontal_speed:.2f} m/s across, tilt {self.tilt_deg:.0f} deg ({', '.join(self.reasons)})")


class Vehicle:
    def __init__(self, airframe: Airframe, motor_time_constant: float = 0.02, ground_friction: float = 0.6, events=(),
                 physics: PhysicsConfig | None = None, surfaces=(), tool_tip=(0.0, 0.0, 0.0)):
        self.airframe = airframe
        self.n = airframe.n_rotors
        self.body = RigidBody(airframe.mass, airframe.inertia, GRAVITY_NED)
        self.motor_map = MotorMap.from_airframe(airframe)
        self.M = np.array(airframe.effectiveness)
        self.tau = float(motor_time_constant)
        self.mu = float(ground_friction)
        self.physics = physics = physics if physics is not None else PhysicsConfig.ideal()
        self.x = RigidBodyState.at_rest().flat()
        self._state_of = self._state = None  # Vehicle.state's cache
        self.time = 0.0
        self.landed = True
        self.touchdowns = 0
        self.last_touchdown_speed = 0.0
        self.crash: Crash | None = None
        self.commands = np.full(self.n, np.nan)  # applied normalised commands (NaN = stopped)
        self.thrusts = np.zeros(self.n)  # N, each rotor's thrust averaged over the last step
        self.rotor_speeds = np.zeros(self.n)  # signed; rad/s with hardware.propeller, else Omega / Omega_max
        self._w = [0.0] * self.n
        self._w_target = [0.0] * self.n  # at the reference voltage
        self.failed = np.zeros(self.n, dtype=bool)
        self.specific_force = np.array([0.0, 0.0, -GRAVITY_NED[2]])  # body FRD, what an IMU reads
        self._events = sorted(events, key=lambda e: e.at)
        self._next_event = 0
        self._active: list[Event] = []  # wrench/impulse/wind events in force
        self.surfaces = {sf.name: sf for sf in surfaces}
        self.tool_tip = np.array(tool_tip, dtype=float)
        self.contact_wrench = NO_WRENCH  # body [tau; f] the surfaces applied over the last step
        # body [tau; f] of everything but rotors and gravity over the last step: contact, scripted
        # wrenches, wind (its world force as a body force), the ground's force while landed: what
        # an external-wrench observer sees
        self.external_wrench = NO_WRENCH
        self.in_contact = False
        self._air = (0.0, 0.0, 0.0)  # world velocity of the air (the wind events')
        self._prev = None  # (omega, v, pack volts) at the start of the last step, and its length

        hw = physics.hardware
        prop = hw.propeller
        # Rotor speed units: rad/s from the propeller's k_T; without one, speeds are normalised
        # (Omega = 1 at thrust_max, k = thrust_max). Reverse thrust at the same speed is weaker by
        # |thrust_min| / thrust_max: the same motor turning the other way, a propeller built for one.
        self._rotors = []
        for rot in airframe.rotors:
            k_pos = prop.thrust_coefficient if prop is not None else rot.thrust_max
            k_neg = k_pos * (-rot.thrust_min) / rot.thrust_max
            r = tuple(float(c) for c in rot.position)
            u = tuple(float(c) for c in rot.axis)
            mt = (r[1] * u[2] - r[2] * u[1] + rot.km * u[0], r[2] * u[0] - r[0] * u[2] + rot.km * u[1],
                  r[0] * u[1] - r[1] * u[0] + rot.km * u[2])
            sigma = math.copysign(1.0, rot.km) if rot.km != 0.0 else 0.0
            s = (-sigma * u[0], -sigma * u[1], -sigma * u[2])  # spin axis for Omega > 0
            self._rotors.append((r, u, mt, s, k_pos, k_neg))
        self._prop = prop
        self._rho = physics.air_density
        self._k_h = prop.h_force if (prop is not None and physics.rotor_drag) else 0.0
        self._j_r = prop.inertia if (prop is not None and physics.rotor_inertia) else 0.0
        self._drag_area = hw.body.drag_area if physics.body_drag else None
        self._ge = (0.5 * prop.diameter, hw.body.rotor_height) if physics.ground_effect else None
        self._inflow = Inflow(prop, physics.air_density) if physics.inflow else None
        self._aero = physics.inflow or self._k_h > 0.0 or self._ge is not None
        self._c_p = hw.motor.power_coefficient if (hw.motor is not None) else 0.0
        self._yaw_friction = hw.body.gear_radius if physics.yaw_friction else None

        self.battery = Battery(hw.battery, physics.initial_charge) if physics.battery else None
        if self.battery is not None:
            self._v_table = (hw.motor.table_source_voltage, hw.motor.table_source_resistance)
        self._motor_current = [0.0] * self.n  # A, each motor's over the last step (battery only)
        self._motor_current_prev = [0.0] * self.n  # and over the one before
        self.battery_cells = hw.battery.cells if hw.battery is not None else 4
        self._update_battery_attributes()

    # -- inputs ---------------------------------------------------------------------------
    def set_commands(self, commands) -> None:
        """Normalised motor commands in [-1, 1] (NaN = motor stopped); held until changed."""
        c = np.asarray(commands, dtype=float)
        if c.shape != (self.n,):
            raise ValueError(f"expected {self.n} motor commands, got shape {c.shape}")
        self.commands = c.copy()
        target = self.motor_map.command_to_thrust_list(c.tolist())  # NaN (stop) -> 0 N
        for i, (_, _, _, _, k_pos, k_neg) in enumerate(self._rotors):
            t = target[i]
            if self.failed[i] or self.crash is not None:
                w = 0.0
            elif t > 0.0:
                w = math.sqrt(t / k_pos)
            elif t < 0.0 and k_neg > 0.0:
                w = -math.sqrt(-t / k_neg)
            else:
                w = 0.0
            self._w_target[i] = w

    def stop_motors(self) -> None:
        self.set_commands(np.full(self.n, np.nan))

    def fail_rotor(self, index: int) -> None:
        """0-based rotor index; a failed rotor produces no thrust and no drag torque."""
        self.failed[index] = True
        self._w_target[index] = 0.0
        self._w[index] = 0.0
        self.thrusts[index] = 0.0
        self.rotor_speeds[index] = 0.0

    # -- state ----------------------------------------------------------------------------
    @property
    def state(self) -> RigidBodyState:
        """The state as arrays, made once per step (x is a new tuple after every change) and
        read-only: the telemetry encoders and the autopilot profile ask for it several times a
        step, and none may change what the others see."""
        x = self.x
        if self._state_of is not x:
            a = np.array(x, dtype=float)
            a.flags.writeable = False
            self._state, self._state_of = RigidBodyState(a[:9].reshape(3, 3), a[9:12], a[12:15], a[15:18]), x
        return self._state

    @property
    def crashed(self) -> bool:
        return self.crash is not None

    def attitude_flat(self) -> tuple:
        """(R row-major as 9 floats, body angular velocity as 3): the attitude part of the state
        without building arrays, for the simulated flight controller's every-step loops."""
        x = self.x
        return x[0:9], x[12:15]

    def velocity_world(self) -> np.ndarray:
        x = self.x
        return np.array(x[0:9]).reshape(3, 3) @ np.array(x[15:18])

    # -- stepping -------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        self._fire_events()
        if self.crash is not None:
            if self.in_contact or self.external_wrench is not NO_WRENCH:  # nothing is computed on a wreck
                self.contact_wrench, self.external_wrench, self.in_contact = NO_WRENCH, NO_WRENCH, False
            self.time += dt
            self._battery_step(dt)
            return
        x = self.x
        V0 = (x[0] * x[15] + x[1] * x[16] + x[2] * x[17], x[3] * x[15] + x[4] * x[16] + x[5] * x[17],
              x[6] * x[15] + x[7] * x[16] + x[8] * x[17])
        rotors = self.rotor_wrench(dt)
        wrench = rotors
        force_world = np.zeros(3)
        if self._active:
            wrench, force_world = self._disturbances(np.array(wrench), force_world)
        if self.surfaces:
            self.contact_wrench = self._contact()
            self.in_contact = self.contact_wrench is not NO_WRENCH
            wrench = np.asarray(wrench) + self.contact_wrench
        if self._active or self.surfaces:
            # everything but the rotors (and their aerodynamics: rotor_wrench's drag, inflow,
            # ground effect) and gravity: what an external-wrench observer is measured against
            ext = np.asarray(wrench, dtype=float) - np.array(rotors)
            if force_world.any():
                ext[3:] += np.array(x[0:9]).reshape(3, 3).T @ force_world
            self.external_wrench = ext
        elif self.external_wrench is not NO_WRENCH:  # (an identity test: ndarray.any() cost more than the rest of this)
            self.external_wrench = NO_WRENCH
        if self.landed and not self._lifts_off(wrench, force_world):
            ground = self._slide(wrench, force_world, dt)
            # the ground's force is external too (its levelling torque is not modelled as a torque)
            self.external_wrench = self.external_wrench + np.concatenate([np.zeros(3), np.array(x[0:9]).reshape(3, 3).T @ ground])
            self._prev = None  # the ground sets the velocity: no smooth history to extrapolate
        else:
            self.landed = False
            fw = tuple(force_world.tolist()) if self._active else None
            # Python floats in: numpy's float64 scalars would make every operation of the step dearer
            self.x = self.body.step_flat(self.x, tuple(wrench.tolist() if isinstance(wrench, np.ndarray) else wrench), dt, fw)
            if self.x[11] > 0.0:
                self._touch_down()
                self._prev = None
        self.time += dt
        x = self.x
        # Specific force R^T (a - g), a the mean world acceleration over the step.
        ax = (x[0] * x[15] + x[1] * x[16] + x[2] * x[17] - V0[0]) / dt - GRAVITY_NED[0]
        ay = (x[3] * x[15] + x[4] * x[16] + x[5] * x[17] - V0[1]) / dt - GRAVITY_NED[1]
        az = (x[6] * x[15] + x[7] * x[16] + x[8] * x[17] - V0[2]) / dt - GRAVITY_NED[2]
        self.specific_force = np.array([x[0] * ax + x[3] * ay + x[6] * az, x[1] * ax + x[4] * ay + x[7] * az,
                                        x[2] * ax + x[5] * ay + x[8] * az])
        self._battery_step(dt)

    def rotor_wrench(self, h: float) -> list:
        """Steps 2-4 of the module docstring for the rotors (and body drag): the body wrench
        [tau; f] to hold over the next h seconds. It advances the rotor speeds by h (step()
        calls it once per step). The velocity-dependent terms (inflow, drag, gyroscopic) and the
        pack voltage are taken at the step's midpoint, extrapolated from the previous step
        (x + (x - x_prev) / 2), which makes them second-order accurate like the rest; after a
        touch-down or a change of step they restart from the current values. Scalar Python:
        numpy's per-call cost on 6-vectors would be most of the step."""
        x = self.x
        wx, wy, wz = x[12], x[13], x[14]
        vx, vy, vz = x[15], x[16], x[17]
        now = (wx, wy, wz, vx, vy, vz, self.battery.voltage if self.battery is not None else 0.0)
        prev, self._prev = self._prev, (now, h)
        if prev is not None and prev[1] == h:
            b = prev[0]
            wx, wy, wz = 1.5 * wx - 0.5 * b[0], 1.5 * wy - 0.5 * b[1], 1.5 * wz - 0.5 * b[2]
            vx, vy, vz = 1.5 * vx - 0.5 * b[3], 1.5 * vy - 0.5 * b[4], 1.5 * vz - 0.5 * b[5]
            # The pack's figures after a step are those of its middle (its mean power): one
            # whole step on to the middle of this one.
            v_mid = 2.0 * now[6] - b[6]
            i_extrapolate = True
        else:
            v_mid = now[6]
            i_extrapolate = False
        ax_, ay_, az_ = self._air
        if ax_ or ay_ or az_:  # air-relative body velocity v - R^T V_air
            vx -= x[0] * ax_ + x[3] * ay_ + x[6] * az_
            vy -= x[1] * ax_ + x[4] * ay_ + x[7] * az_
            vz -= x[2] * ax_ + x[5] * ay_ + x[8] * az_
        battery = self.battery
        if battery is not None:
            v_pack = v_mid
            v_oc_table, r_table = self._v_table
            currents = self._motor_current
            if i_extrapolate:
                i_mid = [2.0 * a - b for a, b in zip(currents, self._motor_current_prev)]
            else:
                i_mid = currents
            self._motor_current_prev = list(currents)
        tau, aero, k_h, j_r, ge = self.tau, self._aero, self._k_h, self._j_r, self._ge
        inflow = self._inflow
        tx = ty = tz = fx = fy = fz = 0.0
        hx = hy = hz = 0.0  # rotor angular momentum, body
        power = 0.0
        c_p = self._c_p
        thrusts = self.thrusts
        speeds = self.rotor_speeds
        ws, targets = self._w, self._w_target
        for i, (r, u, mt, s, k_pos, k_neg) in enumerate(self._rotors):
            w0 = ws[i]
            target = targets[i]
            if battery is not None:
                target *= v_pack / (v_oc_table - r_table * i_mid[i])
            w1, wm, T = lag_step(w0, target, h, tau, k_pos, k_neg)
            ws[i] = w1
            speeds[i] = w1
            if aero and T != 0.0:
                # Hub velocity v + omega x r, its axial part along the thrust and the rest.
                hvx = vx + wy * r[2] - wz * r[1]
                hvy = vy + wz * r[0] - wx * r[2]
                hvz = vz + wx * r[1] - wy * r[0]
                va = hvx * u[0] + hvy * u[1] + hvz * u[2]
                if inflow is not None:  # at the step's rms rotor speed, sqrt(|T| / k)
                    T *= inflow.factor(va if T > 0.0 else -va, math.sqrt(abs(T) / (k_pos if T > 0.0 else k_neg)))
                if ge is not None:
                    T *= self._ground_effect(r, u, T, ge)
                if k_h > 0.0:
                    c = -k_h * abs(T)
                    dfx, dfy, dfz = c * (hvx - va * u[0]), c * (hvy - va * u[1]), c * (hvz - va * u[2])
                    fx += dfx
                    fy += dfy
                    fz += dfz
                    tx += r[1] * dfz - r[2] * dfy
                    ty += r[2] * dfx - r[0] * dfz
                    tz += r[0] * dfy - r[1] * dfx
            thrusts[i] = T
            tx += mt[0] * T
            ty += mt[1] * T
            tz += mt[2] * T
            fx += u[0] * T
            fy += u[1] * T
            fz += u[2] * T
            if j_r > 0.0:
                # Spin-up reaction -J_r dOmega/dt s (exact over the step: the speed change / h).
                c = -j_r * (w1 - w0) / h
                tx += c * s[0]
                ty += c * s[1]
                tz += c * s[2]
                c = j_r * wm
                hx += c * s[0]
                hy += c * s[1]
                hz += c * s[2]
            if battery is not None:
                p = c_p * abs(wm) ** 3
                power += p
                currents[i] = p / v_pack
        if j_r > 0.0:  # gyroscopic torque -omega x h_r
            tx -= wy * hz - wz * hy
            ty -= wz * hx - wx * hz
            tz -= wx * hy - wy * hx
        if self._drag_area is not None:
            dx, dy, dz = body_drag_force((vx, vy, vz), self._drag_area, self._rho)
            fx += dx
            fy += dy
            fz += dz
        self._power = power
        return [tx, ty, tz, fx, fy, fz]

    def _ground_effect(self, r, u, T: float, ge) -> float:
        """Cheeseman-Bennett factor of one rotor: z is the distance to the ground along its wake."""
        radius, rotor_height = ge
        x = self.x
        wake_down = -math.copysign(1.0, T) * (x[6] * u[0] + x[7] * u[1] + x[8] * u[2])  # world z of the wake
        if wake_down <= 0.05:
            return 1.0
        hub = rotor_height - x[11] - (x[6] * r[0] + x[7] * r[1] + x[8] * r[2])
        return ground_effect_factor(hub / wake_down, radius)

    def _battery_step(self, dt: float) -> None:
        if self.battery is not None:
            self.battery.step(getattr(self, "_power", 0.0) + self.physics.hardware.battery.avionics_power, dt)
            self._power = 0.0
            self._update_battery_attributes()

    def _update_battery_attributes(self) -> None:
        """What BATTERY_STATUS / SYS_STATUS carry: V, A (NaN: unknown), % remaining (NaN: unknown)."""
        b = self.battery
        if b is None:
            self.battery_voltage, self.battery_current, self.battery_remaining = _NOMINAL_PACK_V, math.nan, math.nan
            self.battery_consumed_mah = self.battery_energy_j = math.nan
        else:
            self.battery_voltage, self.battery_current, self.battery_remaining = b.voltage, b.current, b.remaining
            self.battery_consumed_mah, self.battery_energy_j = b.consumed_mah, b.energy_j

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
                    self.contact_wrench = NO_WRENCH
                    self.in_contact = False
            else:
                self._active.append(ev)
        self._active = [e for e in self._active if e.type == "wind" or self.time < e.at + e.duration - 1e-12]
        air = [0.0, 0.0, 0.0]
        for e in self._active:
            if e.type == "wind":
                air = [a + b for a, b in zip(air, e.velocity)]
        self._air = tuple(air)

    def _contact(self) -> np.ndarray:
        """The surfaces' body wrench [tau; f] on the tool tip at the current state (module doc);
        NO_WRENCH when no surface touches it.
        Python floats: it runs on every physics step while a surface exists, and numpy's
        per-call cost on 3-vectors was most of it."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz, wx, wy, wz, vx, vy, vz = self.x
        rx, ry, rz = self.tool_tip.tolist()
        # the tip: position p + R r, velocity R (v + omega x r), world
        tx, ty, tz = px + r00 * rx + r01 * ry + r02 * rz, py + r10 * rx + r11 * ry + r12 * rz, pz + r20 * rx + r21 * ry + r22 * rz
        bx, by, bz = vx + (wy * rz - wz * ry), vy + (wz * rx - wx * rz), vz + (wx * ry - wy * rx)
        ux0, uy0, uz0 = r00 * bx + r01 * by + r02 * bz, r10 * bx + r11 * by + r12 * bz, r20 * bx + r21 * by + r22 * bz
        Fx = Fy = Fz = 0.0
        for sf in self.surfaces.values():
            nx, ny, nz = sf.normal
            qx, qy, qz = sf.point
            d = (qx - tx) * nx + (qy - ty) * ny + (qz - tz) * nz
            if d <= 0.0:
                continue
            vn = ux0 * nx + uy0 * ny + uz0 * nz
            fn = max(0.0, sf.stiffness * d - sf.damping * vn)
            ux, uy, uz = ux0 - vn * nx, uy0 - vn * ny, uz0 - vn * nz  # the tip's sliding velocity
            k = sf.friction * fn / max(math.sqrt(ux * ux + uy * uy + uz * uz), V_STICK)
            Fx += fn * nx - k * ux
            Fy += fn * ny - k * uy
            Fz += fn * nz - k * uz
        if not (Fx or Fy or Fz):
            return NO_WRENCH
        fx, fy, fz = r00 * Fx + r10 * Fy + r20 * Fz, r01 * Fx + r11 * Fy + r21 * Fz, r02 * Fx + r12 * Fy + r22 * Fz  # R^T F
        return np.array((ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx, fx, fy, fz))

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
        return R @ np.asarray(wrench[3:]) + force_world + self.airframe.mass * np.array(GRAVITY_NED)

    def _lifts_off(self, wrench, force_world) -> bool:
        return self._net_world_force(wrench, force_world)[2] < 0.0

    def _slide(self, wrench, force_world, dt: float) -> np.ndarray:
        """On the ground: level, no vertical motion, Coulomb friction on the horizontal motion
        and, with yaw_friction, on the yaw (torque limit mu N r_gear). Returns the ground's world
        force on the vehicle."""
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
        yaw = math.atan2(R[1, 0], R[0, 0])
        r_new = 0.0
        if self._yaw_friction is not None:
            r = x[14]  # level: the body z rate is the yaw rate
            r_new = yaw_friction_step(r, float(wrench[2]), self.mu * max(normal, 0.0) * self._yaw_friction,
                                      float(self.airframe.inertia[2, 2]), dt)
            yaw += 0.5 * dt * (r + r_new)
        R_level = rot_z(yaw)
        v_body = R_level.T @ np.array([vh_new[0], vh_new[1], 0.0])
        self.x = tuple(R_level.ravel().tolist() + p.tolist() + [0.0, 0.0, r_new] + v_body.tolist())
        # the ground's force on the vehicle (world): what holds it at z = 0 and what friction did
        return np.array([m * (vh_new[0] - vh[0]) / dt - Fh[0], m * (vh_new[1] - vh[1]) / dt - Fh[1], -normal])

    def _touch_down(self) -> None:
        x = self.x
        R = np.array(x[0:9]).reshape(3, 3)
        V = R @ np.array(x[15:18])
        self.last_touchdown_speed = float(max(V[2], 0.0))
        self.touchdowns += 1
        self.landed = True
        if self.physics.crash:
            lim = self.physics.crash_limits
            across = float(np.hypot(V[0], V[1]))
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(R[2, 2])))))
            reasons = tuple(name for name, bad in (
                ("vertical_speed", V[2] > lim.vertical_speed),
                ("horizontal_speed", across > lim.horizontal_speed),
                ("tilt", tilt > lim.tilt_deg)) if bad)
            if reasons:
                self.crash = Crash(self.time, float(V[2]), across, tilt, reasons, (float(x[9]), float(x[10]), 0.0))
                # It lies where it hit, as it hit; the motors are broken: stopped for good.
                for i in range(self.n):
                    self._w[i] = self._w_target[i] = 0.0
                self.thrusts[:] = 0.0
                self.rotor_speeds[:] = 0.0
                self.x = tuple(list(x[0:9]) + [x[9], x[10], 0.0] + [0.0] * 6)
                return
        yaw_rate = float((R @ np.array(x[12:15]))[2]) if self._yaw_friction is not None else 0.0
        R_level = rot_z(math.atan2(R[1, 0], R[0, 0]))
        v_body = R_level.T @ np.array([V[0], V[1], 0.0])
        self.x = tuple(R_level.ravel().tolist() + [x[9], x[10], 0.0] + [0.0, 0.0, yaw_rate] + v_body.tolist())


def yaw_friction_step(rate: float, torque: float, limit: float, j_zz: float, dt: float) -> float:
    """Coulomb friction on the yaw of a vehicle standing on its gear: at rest it holds while
    |torque| <= limit (= mu N r_gear); turning, the friction -limit sign(rate) decelerates it
    and stops it rather than reverse it. Returns the yaw rate after dt."""
    if abs(rate) < _STILL:
        if abs(torque) <= limit:
            return 0.0
        return dt * (torque - math.copysign(limit, torque)) / j_zz
    new = rate + dt * (torque - math.copysign(limit, rate)) / j_zz
    return 0.0 if new * rate <= 0.0 else new
