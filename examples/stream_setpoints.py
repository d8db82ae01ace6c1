"""Stream live 6-DoF setpoints to a running hexa-offboard service from another process.

    hexa-offboard run --config my.yaml        # with setpoints: {enabled: true} (docs/api.md)
    python examples/stream_setpoints.py --endpoint 127.0.0.1:14590 --count 300

Plain MAVLink over UDP to the service's setpoint endpoint: a HEARTBEAT to be heard, then, for
every state the service sends back (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, HOME_POSITION once
it flies), one datagram: once the vehicle is flying at least 0.8 m up, a
SET_POSITION_TARGET_LOCAL_NED on a circle about the take-off point plus a SET_ATTITUDE_TARGET
yawing and rolling on its own schedule (the attitude is independent of the motion). Paced by the
service's own states, so it keeps in step with any clock the service runs on (also lockstep).
After --count setpoints it stops; the service holds, then lands (setpoints.land_after_s).
`--bad` replaces two of them with a NaN and an out-of-geofence position, which the service
refuses and counts (summary.json `setpoints.refused`).
"""

import argparse
import math
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

# type_mask: x, y, z and yaw used; velocity (8, 16, 32), acceleration (64, 128, 256), yaw rate (2048) ignored
POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048
ATT_ONLY = 1 | 2 | 4  # body rates ignored, the attitude used (the service never uses the thrust field)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--endpoint", default="127.0.0.1:14590", help="the service's setpoints.listen (default: %(default)s)")
    p.add_argument("--count", type=int, default=300, help="setpoints to send, one per state heard (default: %(default)s)")
    p.add_argument("--radius", type=float, default=0.4, help="circle radius, m")
    p.add_argument("--height", type=float, default=1.0, help="height above the take-off point, m")
    p.add_argument("--bad", action="store_true", help="send one NaN and one out-of-geofence setpoint among them")
    p.add_argument("--wait", type=float, default=30.0, help="give up after the service has been silent this long, s (default: %(default)s)")
    p.add_argument("--system-id", type=int, default=1, help="the service's link.system_id")
    p.add_argument("--component-id", type=int, default=191, help="the service's link.component_id")
    args = p.parse_args()
    host, _, port = args.endpoint.rpartition(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, int(port)))
    mav = mavlink2.MAVLink(None, srcSystem=args.system_id, srcComponent=200)
    mav.robust_parsing = True
    heartbeat = mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)

    def send(buf):
        try:
            sock.send(buf)
        except ConnectionRefusedError:  # the service is not listening (yet): ICMP from an earlier send
            pass

    def recv():
        """The next datagram from the service; None once it has been silent for --wait s."""
        give_up = time.monotonic() + args.wait
        while time.monotonic() < give_up:
            try:
                return sock.recv(4096)
            except socket.timeout:  # silent: say hello again
                send(heartbeat)
            except ConnectionRefusedError:  # not listening (yet): the error comes at once, so wait
                time.sleep(0.2)
                send(heartbeat)
        return None

    sock.settimeout(1.0)
    send(heartbeat)  # to be heard: the service answers whoever sent it a valid frame
    home = pos = None
    sent = k = 0
    t_start = None
    while sent < args.count:
        data = recv()
        if data is None:
            print(f"stream_setpoints: no answer from the service at {args.endpoint} for {args.wait:g} s; sent {sent} setpoints", file=sys.stderr)
            return 1
        msgs = mav.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "HOME_POSITION":
                home = (m.x, m.y, m.z)
            elif m.get_type() == "LOCAL_POSITION_NED":
                pos, t_ms = (m.x, m.y, m.z), m.time_boot_ms
        if pos is None or home is None or home[2] - pos[2] < 0.8:
            send(heartbeat)
            continue  # one datagram per state: the service can pace on it
        if t_start is None:
            t_start = t_ms
        t = (t_ms - t_start) * 1e-3
        a = 0.8 * t  # rad along the circle
        x = home[0] + args.radius * (math.cos(a) - 1.0)  # starts where the vehicle is
        y = home[1] + args.radius * math.sin(a)
        z = home[2] - args.height
        k += 1
        if args.bad and k == 10:
            x = float("nan")
        if args.bad and k == 20:
            x = home[0] + 1000.0
        yaw, roll = 0.5 * math.sin(0.5 * t), 0.15 * math.sin(0.9 * t)
        cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
        q = [cy * cr, cy * sr, sy * sr, sy * cr]  # q = qz(yaw) qx(roll): Z-Y-X with pitch 0
        buf = mav.set_position_target_local_ned_encode(t_ms, args.system_id, args.component_id, mavlink2.MAV_FRAME_LOCAL_NED, POS_ONLY,
                                                       x, y, z, 0, 0, 0, 0, 0, 0, 0.0, 0).pack(mav)  # fmt: skip
        buf += mav.set_attitude_target_encode(t_ms, args.system_id, args.component_id, ATT_ONLY, q, 0, 0, 0, 0.0).pack(mav)
        send(buf)
        sent += 1
    print(f"stream_setpoints: sent {sent} setpoints; stopping (the service holds, then lands)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
