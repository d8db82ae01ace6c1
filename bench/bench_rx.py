"""The service's wire work per datagram: receiving the hot telemetry and packing the setpoint.

Run: python -m bench.bench_rx [--quick] [--json]

- rx_hot_datagram[_signed]: one datagram holding one hot frame (ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED, ODOMETRY, HEARTBEAT in turn, as the flight controller packs them: MAVLink 2,
  trailing zeros trimmed), from the bytes to the validated message handed on: the receive fast
  path (FastReceiver.feed: header walk, CRC with CRC extra, signature and replay check when
  signing is on, the payload unpacked). Baseline: pymavlink's decode of the same bytes in the
  service's Receiver (parse_buffer, its CRC through fastcrc when installed, the same
  SigningSession checks). Target (issue 17): <= 2 us median, CRC and signature included.
- rx_datagram_to_state: the same attitude/position datagrams through the TelemetryDecoder too
  (its sanity checks, the state in floats): what a telemetry sample costs the service in all.
  Baseline: pymavlink + the same decoder (HEXA_OFFBOARD_RX=pymavlink's path).
- rx_unread_datagram: one datagram holding a frame of a message PX4 streams and the service
  does not read (ATTITUDE, HIGHRES_IMU, GLOBAL_POSITION_INT, SYS_STATUS in turn) through the
  service's receiver (`reads`: CRC checked, tlogged, counted, not parsed). Baseline: the same
  receiver without `reads` (pymavlink parses it and the decoder ignores it: before this row).
- crc16_frame: the CRC of one frame (the stdlib formulation; baseline the table-driven loop;
  fastcrc's figure in the note).
- pack_setpoint_actuators / pack_setpoint_attitude_target: Encoder.actuators and
  Encoder.attitude_target (FramePacker: reused buffer, no message object). Baseline: pymavlink's
  msg.pack of a reused message object (the previous Encoder), the same fields.

Every figure is the median of many calls on a warm CPU; in flight caches are colder.
"""

from __future__ import annotations

import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from bench.timing import bench_main, summary_us, time_calls
from hexa_offboard.mavlink.codec import _ATTITUDE_TARGET, ATTITUDE_TARGET_TYPE_MASK, Encoder, TelemetryDecoder
from hexa_offboard.mavlink.fastpath import FastReceiver
from hexa_offboard.mavlink.receiver import Receiver, new_mavlink
from hexa_offboard.signing import SecretKey, SigningConfig, apply_signing

KEY = SecretKey(bytes(range(7, 39)))


def _frames(n: int, signed: bool, kinds=("attitude", "position", "odometry", "heartbeat")) -> list[bytes]:
    fc = new_mavlink(1, 1)
    if signed:
        apply_signing(fc, SigningConfig(True, KEY, "bench", False, 0), time.time())
    cov = [float("nan")] + [0.0] * 20
    out = []
    for k in range(n):
        kind = kinds[k % len(kinds)]
        t = 1000 + k
        if kind == "attitude":
            msg = mav.MAVLink_attitude_quaternion_message(t, 0.99, 0.01, -0.02, 0.1, 0.01, -0.02, 0.03, [0.0] * 4)
        elif kind == "position":
            msg = mav.MAVLink_local_position_ned_message(t, 0.1, -0.2, -1.0, 0.01, 0.02, -0.03)
        elif kind == "odometry":
            msg = mav.MAVLink_odometry_message(t * 1000, 1, 12, 0.1, -0.2, -1.0, [0.99, 0.01, -0.02, 0.1], 0.01, 0.02, -0.03,
                                               0.01, -0.02, 0.03, cov, cov, 0, 1, 100)  # fmt: skip
        elif kind == "attitude_euler":
            msg = mav.MAVLink_attitude_message(t, 0.01, -0.02, 0.1, 0.01, -0.02, 0.03)
        elif kind == "highres_imu":
            msg = mav.MAVLink_highres_imu_message(t * 1000, 0.1, -0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.1, 0.4, 1013.0, 0.0, -12.0, 25.0, 0x1FFF, 0)
        elif kind == "global_position":
            msg = mav.MAVLink_global_position_int_message(t, 473977420, 85455940, 489000, 1000, 10, -20, 30, 9000)
        elif kind == "sys_status":
            msg = mav.MAVLink_sys_status_message(1, 1, 1, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
        else:
            msg = mav.MAVLink_heartbeat_message(13, 12, 157, 6 << 16, 4, 3)
        out.append(bytes(msg.pack(fc)))
        fc.seq = (fc.seq + 1) % 256
    return out


def _receivers(signed: bool, fast: bool, decoder=None):
    rx = new_mavlink(1, 191)
    session = apply_signing(rx, SigningConfig(True, KEY, "bench", False, 0), time.time()) if signed else None
    on_message = (lambda m, a, t: decoder.handle(m, t)) if decoder is not None else (lambda m, a, t: None)
    if fast:
        return FastReceiver(rx, on_message, decoder=decoder, signing=session)
    return Receiver(rx, on_message)


def _rx_row(signed: bool, n: int) -> dict:
    frames = _frames(2 * n, signed)  # distinct timestamps: no replay rejection on the second pass
    ours = _receivers(signed, True)
    base = _receivers(signed, False)
    a = time_calls(ours.feed, [(f,) for f in frames[:n]], warmup=0)
    b = time_calls(base.feed, [(f,) for f in frames[n:]], warmup=0)
    assert ours.counters.frames == n and base.counters.frames == n, (ours.counters, base.counters)
    out = summary_us(a, b)
    out.update(target=2.0, note=f"FastReceiver.feed, {'signed (SHA-256 + replay check)' if signed else 'unsigned'}; "
                                "baseline pymavlink parse_buffer in Receiver; ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY, HEARTBEAT")  # fmt: skip
    return out


def _state_row(n: int) -> dict:
    frames = _frames(2 * n, False, kinds=("attitude", "position"))
    dec_a, dec_b = TelemetryDecoder("attitude_position", 1, 1), TelemetryDecoder("attitude_position", 1, 1)
    ours, base = _receivers(False, True, dec_a), _receivers(False, False, dec_b)
    a = time_calls(ours.feed, [(f,) for f in frames[:n]], warmup=0)
    b = time_calls(base.feed, [(f,) for f in frames[n:]], warmup=0)
    assert dec_a.accepted > 0.9 * n and dec_b.accepted > 0.9 * n
    out = summary_us(a, b)
    out["note"] = "datagram -> TelemetryDecoder state (checks, combine, state in floats); baseline pymavlink + the same decoder"
    return out


def _unread_row(n: int) -> dict:
    from hexa_offboard.mavlink.codec import HANDLED_MESSAGES, message_ids

    frames = _frames(n, False, kinds=("attitude_euler", "highres_imu", "global_position", "sys_status"))
    rows = []
    for reads in (message_ids(HANDLED_MESSAGES | {"SYSTEM_TIME"}), None):
        dec = TelemetryDecoder("attitude_position", 1, 1)
        rx = FastReceiver(new_mavlink(1, 191), lambda m, a, t, d=dec: d.handle(m, t), decoder=dec, reads=reads)
        rows.append(time_calls(rx.feed, [(f,) for f in frames], warmup=0))
        assert (rx.counters.unread if reads else rx.counters.frames) == n, rx.counters
    out = summary_us(*rows)
    out["note"] = "ATTITUDE, HIGHRES_IMU, GLOBAL_POSITION_INT, SYS_STATUS from the FC: checked and counted, not parsed; baseline parsed by pymavlink, then ignored"
    return out


def _pack_rows(n: int) -> dict:
    enc = Encoder(new_mavlink(1, 191), 1, 1)
    ref = new_mavlink(1, 191)
    sact = mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8)
    controls = [[0.1 * ((k + i) % 7) - 0.3 for i in range(6)] for k in range(100)]

    def pymavlink_actuators(t, c):
        sact.time_usec = t
        sact.controls = [float(x) for x in c] + [0.0, 0.0]
        buf = sact.pack(ref)
        ref.seq = (ref.seq + 1) % 256
        return buf

    att = mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)

    def pymavlink_attitude(t, q, tb):
        payload = _ATTITUDE_TARGET.pack(t, *q, 0.0, 0.0, 0.0, min(1.0, abs(tb[2])), 1, 1, ATTITUDE_TARGET_TYPE_MASK, *tb)
        buf = att._pack(ref, mav.MAVLink_set_attitude_target_message.crc_extra, payload)
        ref.seq = (ref.seq + 1) % 256
        return buf

    reps = max(1, n // 100)
    args = [(1000 + k, c) for k, c in enumerate(controls)]
    out = {"pack_setpoint_actuators": summary_us(time_calls(enc.actuators, args, reps), time_calls(pymavlink_actuators, args, reps))}
    out["pack_setpoint_actuators"]["note"] = "Encoder.actuators (SET_ACTUATOR_CONTROL_TARGET, 6 motors); baseline pymavlink msg.pack, reused message"
    qargs = [(1000 + k, (0.99, 0.01, -0.02, 0.1), (0.01 * (k % 5), -0.02, -0.5)) for k in range(100)]
    out["pack_setpoint_attitude_target"] = summary_us(time_calls(enc.attitude_target, qargs, reps), time_calls(pymavlink_attitude, qargs, reps))
    out["pack_setpoint_attitude_target"]["note"] = "Encoder.attitude_target (SET_ATTITUDE_TARGET + thrust_body); baseline pymavlink _pack of the same payload"
    return out


def _crc_row(n: int) -> dict:
    """The CRC of one telemetry frame with its CRC extra: the stdlib formulation the fast path
    uses, beside the table-driven pure-Python reference; fastcrc (a compiled CRC pymavlink
    installs) in the note, when importable."""
    from hexa_offboard.mavlink.fastpath import crc16_mcrf4xx, crc16_mcrf4xx_table

    body = _frames(1, False, kinds=("attitude",))[0][1:-2] + bytes([mav.MAVLink_attitude_quaternion_message.crc_extra])
    reps = max(1, n // 100)
    out = summary_us(time_calls(crc16_mcrf4xx, [(body,)] * 100, reps), time_calls(crc16_mcrf4xx_table, [(body,)] * 100, max(1, reps // 10)))
    out["note"] = f"CRC-16/MCRF4XX of a {len(body)}-byte ATTITUDE_QUATERNION body + CRC extra (bytes.translate + binascii.crc_hqx); baseline the table-driven Python loop"
    try:
        import fastcrc

        f = fastcrc.crc16.mcrf4xx
        out["note"] += f"; fastcrc {float(np.median(time_calls(f, [(body, 0xFFFF)] * 100, reps))) * 1e6:.2f} us"
    except ImportError:
        out["note"] += "; fastcrc not installed"
    return out


def run(quick: bool = False) -> dict:
    n = 2000 if quick else 20000
    out = {"rx_hot_datagram": _rx_row(False, n), "rx_hot_datagram_signed": _rx_row(True, n), "rx_datagram_to_state": _state_row(n),
           "rx_unread_datagram": _unread_row(n), "crc16_frame": _crc_row(n)}
    out.update(_pack_rows(n))
    return out


def main() -> None:
    bench_main("bench.bench_rx", run, __doc__)


if __name__ == "__main__":
    main()
