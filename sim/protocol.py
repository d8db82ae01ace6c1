"""Incoming MAVLink messages -> autopilot actions and replies (pure; called by SimCore).

Every COMMAND_LONG / COMMAND_INT addressed to us gets exactly one COMMAND_ACK, unless the
autopilot profile says its firmware sends none (px4-1.13's DO_SET_ACTUATOR). Messages for
another system or component are dropped and counted (rx_foreign); well-formed messages with
absurd values (non-finite, out of range) are dropped and counted (rx_rejected).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mav

from sim import telemetry
from sim.telemetry import STREAM_NAMES

R = mav  # result codes: R.MAV_RESULT_*


def handle_message(core, link, msg) -> None:
    """The autopilot profile's handlers (setpoints) first, then the simulator's own."""
    kind = msg.get_type()
    handler = core.autopilot.MESSAGE_HANDLERS.get(kind) or _HANDLERS.get(kind)
    if handler is None:
        core.counters.rx_messages += 1  # valid MAVLink we simply do not act on (HEARTBEAT-like)
        return
    if not _addressed_to_us(core, msg):
        core.counters.rx_foreign += 1
        return
    core.counters.rx_messages += 1
    handler(core, link, msg)


def _addressed_to_us(core, msg) -> bool:
    ts = getattr(msg, "target_system", None)
    if ts is not None and ts not in (0, core.cfg.system_id):
        return False
    tc = getattr(msg, "target_component", None)
    return tc is None or tc in (0, core.cfg.component_id)


def _ack(core, link, msg, command: int, result: int) -> None:
    core.send(
        link.name,
        link.encoder.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
    )


# -- commands ------------------------------------------------------------------------------


def _command_long(core, link, msg) -> None:
    params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
    _answer(core, link, msg, params)


def _command_int(core, link, msg) -> None:
    # COMMAND_INT carries params 5 and 6 as integers x, y (used as they are) and param 7 as z.
    params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
    _answer(core, link, msg, params)


def _answer(core, link, msg, params: list) -> None:
    """Run the command, ack it, then send what it asked for (PX4 acks first). A profile's
    command returning None is not answered (as that firmware does not answer it)."""
    replies: list = []
    own = core.autopilot.COMMANDS.get(msg.command)
    if own is not None:
        result = own(params)
    else:
        fn = _COMMANDS.get(msg.command)
        result = R.MAV_RESULT_UNSUPPORTED if fn is None else fn(core, link, params, replies)
    if result is not None:
        _ack(core, link, msg, msg.command, result)
    for build in replies:
        core.send(link.name, build(core, link.encoder))


def _cmd_arm(core, link, p, replies) -> int:
    # MAVSDK sends NaN in the parameters it does not use (param2: no force); PX4 compares param2
    # with the force magic, which NaN is not
    if not math.isfinite(p[0]):
        return R.MAV_RESULT_DENIED
    return core.autopilot.command_arm(core.time, p[0], p[1] if math.isfinite(p[1]) else 0.0)


def _cmd_set_mode(core, link, p, replies) -> int:
    if not all(math.isfinite(x) for x in p[:3]) or p[1] != int(p[1]) or p[2] != int(p[2]):
        return R.MAV_RESULT_DENIED
    return core.autopilot.command_set_mode(core.time, p[0], int(p[1]), int(p[2]))


def _cmd_nav_land(core, link, p, replies) -> int:
    return core.autopilot.command_set_mode(core.time, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)


def _cmd_rtl(core, link, p, replies) -> int:
    return core.autopilot.command_set_mode(core.time, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 5)


def _stream_for(msg_id: float) -> str | None:
    if not math.isfinite(msg_id) or msg_id != int(msg_id):
        return None
    return STREAM_NAMES.get(int(msg_id))


def _cmd_set_message_interval(core, link, p, replies) -> int:
    name = _stream_for(p[0])
    interval_us = p[1]
    if name is None or not math.isfinite(interval_us) or interval_us < -1:
        return R.MAV_RESULT_DENIED
    if interval_us == -1:
        interval = math.inf
    elif interval_us == 0:
        interval = link.default_interval[name]
    else:
        interval = core.autopilot.message_interval(interval_us)
        if interval is None:
            return R.MAV_RESULT_DENIED
        interval = max(interval, core.dt)  # at most once per physics step
    link.set_interval(name, interval, core.time)
    return R.MAV_RESULT_ACCEPTED


def _cmd_get_message_interval(core, link, p, replies) -> int:
    name = _stream_for(p[0])
    if name is None:
        msg_id = int(p[0]) if math.isfinite(p[0]) else 0
        replies.append(lambda core, m: m.message_interval_encode(msg_id & 0xFFFF, 0))  # 0: not available
        return R.MAV_RESULT_ACCEPTED
    interval_us = link.interval_us(name)
    replies.append(lambda core, m: m.message_interval_encode(int(p[0]), interval_us))
    return R.MAV_RESULT_ACCEPTED


def _cmd_request_message(core, link, p, replies) -> int:
    if not math.isfinite(p[0]) or p[0] != int(p[0]):
        return R.MAV_RESULT_DENIED
    msg_id = int(p[0])
    if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        replies.append(telemetry.autopilot_version)
        return R.MAV_RESULT_ACCEPTED
    name = STREAM_NAMES.get(msg_id)
    if name is None:
        return R.MAV_RESULT_DENIED
    replies.append(telemetry.BUILDERS[name])
    return R.MAV_RESULT_ACCEPTED


def _cmd_request_capabilities(core, link, p, replies) -> int:
    if p[0] != 1:
        return R.MAV_RESULT_DENIED
    replies.append(telemetry.autopilot_version)
    return R.MAV_RESULT_ACCEPTED


_COMMANDS = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
    mav.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
    mav.MAV_CMD_NAV_LAND: _cmd_nav_land,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
    mav.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_capabilities,
}


# -- other messages ------------------------------------------------------------------------


def _set_mode(core, link, msg) -> None:
    result = core.autopilot.set_mode_message(core.time, msg.base_mode, msg.custom_mode)
    _ack(core, link, msg, mav.MAV_CMD_DO_SET_MODE, result)


def _timesync(core, link, msg) -> None:
    if msg.tc1 == 0:  # a request; tc1 != 0 is someone's answer to their own request
        # tc1 = 0 would read as a request, so the answer at boot (t = 0) says 1 ns.
        core.send(link.name, link.encoder.timesync_encode(max(1, int(core.time * 1e9)), msg.ts1))


# MAVLink FTP (FILE_TRANSFER_PROTOCOL's payload: seq u16, session, opcode, size, req_opcode,
# burst_complete, padding, offset u32, data): the simulator has no files. PX4 with FTP on answers
# an open of a missing file with NAK kErrFailErrno + errno (mavlink_ftp.cpp _workOpen), with FTP
# off nothing at all (mavlink_receiver.cpp: `if (_mavlink->ftp_enabled())`), which leaves a client
# waiting for its timeout; here every request gets that NAK at once, Terminate/Reset an ACK.
FTP_ACK, FTP_NAK, FTP_TERMINATE, FTP_RESET, FTP_OPEN_RO = 128, 129, 1, 2, 4
FTP_ERR_FAIL_ERRNO, ENOENT = 2, 2


def _ftp(core, link, msg) -> None:
    if msg.target_network not in (0,):
        core.counters.rx_foreign += 1
        return
    req = bytes(msg.payload)
    if len(req) < 12:
        core.counters.rx_rejected += 1
        return
    seq, session, opcode = int.from_bytes(req[0:2], "little"), req[2], req[3]
    if opcode in (FTP_TERMINATE, FTP_RESET):
        reply_op, data = FTP_ACK, b""
    else:
        reply_op, data = FTP_NAK, bytes([FTP_ERR_FAIL_ERRNO, ENOENT])
    payload = ((seq + 1) & 0xFFFF).to_bytes(2, "little") + bytes([session, reply_op, len(data), opcode, 0, 0]) + req[8:12] + data
    payload = list(payload + bytes(251 - len(payload)))
    core.send(link.name, link.encoder.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), payload))


def _param_value(core, link, name: str):
    p = core.params
    return link.encoder.param_value_encode(
        name.encode("ascii"), p[name], mav.MAV_PARAM_TYPE_REAL32, len(p), p.index(name)
    )


def _param_request_list(core, link, msg) -> None:
    for name in core.params.names():
        core.send(link.name, _param_value(core, link, name))


def _param_request_read(core, link, msg) -> None:
    if msg.param_index >= 0:
        name = core.params.name_at(msg.param_index)
    else:
        name = _param_name(msg.param_id)
        name = name if name in core.params.names() else None
    if name is None:
        core.counters.rx_rejected += 1  # the protocol says: no answer for an unknown parameter
        return
    core.send(link.name, _param_value(core, link, name))


def _param_set(core, link, msg) -> None:
    name = _param_name(msg.param_id)
    if name not in core.params.names():
        core.counters.rx_rejected += 1
        return
    refused = core.autopilot.param_refused(name, float(msg.param_value)) if math.isfinite(msg.param_value) else None
    if refused:
        core.counters.rx_rejected += 1
        core.statustext(mav.MAV_SEVERITY_WARNING, refused[:50])
    elif core.params.set(name, float(msg.param_value)) is None:
        core.counters.rx_rejected += 1
        core.statustext(mav.MAV_SEVERITY_WARNING, f"Param {name}: {msg.param_value:g} out of range")
    elif name.startswith("SIM_LOSS") or name.startswith("SIM_LAT") or name.startswith("SIM_JIT"):
        core.apply_fault_params()
    # Answer with the value now in force (the old one if the set was refused), as PX4 does.
    core.send(link.name, _param_value(core, link, name))


def _param_name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]


_HANDLERS = {
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "SET_MODE": _set_mode,
    "TIMESYNC": _timesync,
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_SET": _param_set,
    "FILE_TRANSFER_PROTOCOL": _ftp,
}
