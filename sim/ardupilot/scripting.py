"""ArduPilot's Lua scripting, as far as the hexa-offboard scripts use it: a real Lua 5.4
interpreter (lupa.lua54) with bindings that follow ArduPilot's libraries/AP_Scripting/docs/docs.lua,
and its script scheduler (lua_scripts.cpp). Pure apart from Lua: the simulated clock is set by the
caller, and nothing here touches a socket.

    rt = ArduPilotScripting(params={...})
    rt.load_dir("out/scripts")            # every *.lua, in name order (as load_all_scripts_in_dir)
    rt.armed, rt.mode, rt.likely_flying = True, 4, True
    rt.deliver(frame)                     # a wire frame the service sent: parsed, CRC-checked,
                                          # routed and queued as mavlink_message_t bytes
    rt.run_until(now_ms)                  # runs each script when due, at its own time
    rt.active_overrides(now_ms)           # {output: pwm} of the overrides still running
    rt.motor_factors, rt.mode_changes, rt.texts, rt.errors, rt.bridge_counts()

Only the bindings in BINDINGS exist in a script's sandbox; any other global is nil, so a script
using another binding fails the way it would on the vehicle ("attempt to index a nil value").
Each binding checks its argument count and integer arguments as ArduPilot's generated bindings do
(luaL_checkinteger: a float without an integer value is an error). A runtime error, or a run over
SCR_VM_I_COUNT instructions, stops that script and is recorded in `errors`, as ArduPilot does
(the other scripts go on). uint32_t values behave as ArduPilot's LUA_32BITS build gives them to
a script: toint() is a signed 32-bit number; string.unpack's results too (lua_32bits, on by
default: an 8-byte integer that does not fit 32 bits is an error, as in ArduPilot's build with
LUA_32BITS from Tools/ardupilotwaf/boards.py). The scripts' own arithmetic is still 64-bit here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from lupa import lua54
from pymavlink.dialects.v20 import common as mavlink2

from sim.ardupilot.message_t import FrameError, parse_frame, message_t, targets

# Each binding with the docs.lua declaration it implements, as read in the stored
# ArduPilot/ardupilot libraries/AP_Scripting/docs/docs.lua (search ids 46501418 and 4693036316;
# Motors_6DoF also in 2648204063). Where docs.lua's parameter names are known to be wrong the
# note says what the C code does (notes/ardupilot-facts.md 1.1).
BINDINGS = {
    "millis": "function millis() end  ---@return uint32_t_ud -- milliseconds",
    "uint32_t_ud:toint": "function uint32_t_ud:toint() end  ---@return integer",
    "uint32_t_ud:tofloat": "function uint32_t_ud:tofloat() end  ---@return number",
    "mavlink:init": "function mavlink:init(num_rx_msgid, msg_queue_length) end  (C: queue depth first, then id slots, each 0..25)",
    "mavlink:register_rx_msgid": "function mavlink:register_rx_msgid(msg_id) end  ---@return boolean -- false if id has been registered already",
    "mavlink:receive_chan": "function mavlink:receive_chan() end  ---@return string -- bytes, number -- mavlink channel, uint32_t_ud -- receive_timestamp",
    "mavlink:send_chan": "function mavlink:send_chan(chan, msgid, message) end  ---@return boolean -- success",
    "SRV_Channels:set_output_pwm_chan_timeout": "function SRV_Channels:set_output_pwm_chan_timeout(chan, pwm, timeout_ms) end",
    "SRV_Channels:find_channel": "function SRV_Channels:find_channel(function_num) end  ---@return integer|nil",
    "SRV_Channels:get_output_pwm": "function SRV_Channels:get_output_pwm(function_num) end  ---@return integer|nil",
    "SRV_Channels:get_emergency_stop": "function SRV_Channels:get_emergency_stop() end",
    "arming:is_armed": "function arming:is_armed() end  ---@return boolean",
    "vehicle:get_mode": "function vehicle:get_mode() end  ---@return integer",
    "vehicle:set_mode": "function vehicle:set_mode(mode_number) end  ---@return boolean",
    "vehicle:get_likely_flying": "function vehicle:get_likely_flying() end  ---@return boolean",
    "gcs:send_text": "function gcs:send_text(severity, text) end",
    "param:get": "function param:get(name) end  ---@return number|nil",
    "Motors_6DoF:add_motor": "function Motors_6DoF:add_motor(motor_num, roll_factor, pitch_factor, yaw_factor, throttle_factor, forward_factor, right_factor, reversible, testing_order) end",
    "Motors_6DoF:init": "function Motors_6DoF:init(expected_num_motors) end  ---@return boolean",
}

# The Lua standard library a sandbox gets (lua_scripts.cpp create_sandbox: base, math, table,
# string, utf8, and require for APM/scripts/modules; io and the rest of package are left out,
# the scripts use neither).
_BASE = (
    "assert", "error", "ipairs", "next", "pairs", "pcall", "rawequal", "rawget", "rawlen",
    "rawset", "select", "setmetatable", "getmetatable", "tonumber", "tostring", "type", "xpcall",
    "_VERSION", "print",
)  # fmt: skip

_PRELUDE = rb"""
local py, base_names = ...
local U32 = {}
U32.__index = U32
local TWO32 = 4294967296
local function u32(v) return setmetatable({v = v % TWO32}, U32) end
local function coerce(x)
  if getmetatable(x) == U32 then return x.v end
  local i = math.tointeger(x)
  if i == nil then error("uint32_t expected, got " .. type(x), 3) end
  return i % TWO32
end
function U32:toint() local v = self.v; if v >= 2147483648 then v = v - TWO32 end; return v end
function U32:tofloat() return self.v + 0.0 end
U32.__tostring = function(a) return tostring(a.v) end
local ops = {
  __add = function(a, b) return a + b end, __sub = function(a, b) return a - b end,
  __mul = function(a, b) return a * b end, __div = function(a, b) return a // b end,
  __mod = function(a, b) return a % b end, __band = function(a, b) return a & b end,
  __bor = function(a, b) return a | b end, __bxor = function(a, b) return a ~ b end,
  __shl = function(a, b) return a << b end, __shr = function(a, b) return a >> b end,
}
for name, op in pairs(ops) do U32[name] = function(a, b) return u32(op(coerce(a), coerce(b))) end end
U32.__bnot = function(a) return u32(~coerce(a)) end
U32.__eq = function(a, b) return coerce(a) == coerce(b) end
U32.__lt = function(a, b) return coerce(a) < coerce(b) end
U32.__le = function(a, b) return coerce(a) <= coerce(b) end

local function singleton(name, methods, b)
  local obj = {}
  for m, spec in pairs(methods) do
    local nargs, fn = spec[1], spec[2]
    obj[m] = function(self, ...)
      if self ~= obj then error("bad argument #1 to '" .. m .. "' (" .. name .. " expected)", 2) end
      local n = select('#', ...) + 1
      if n ~= nargs + 1 then error(string.format("Got %d arguments, expected %d", n, nargs + 1), 2) end
      return fn(...)
    end
  end
  return setmetatable(obj, {__newindex = function() error("bindings are read-only", 2) end,
                            __metatable = name})
end

local function copy(t) local c = {}; for k, v in pairs(t) do c[k] = v end; return c end

-- string.unpack as ArduPilot's LUA_32BITS build returns it (lstrlib.c unpackint with a 4-byte
-- lua_Integer, float lua_Number): an integer wider than 4 bytes must fit in 32 bits or it is an
-- error, a 4-byte unsigned one comes back signed, floats come back in single precision. Only the
-- results are emulated; the script's own arithmetic stays 64-bit here.
local SIZES = {b = 1, B = 1, h = 2, H = 2, i = 4, I = 4, l = 4, L = 4, j = 4, J = 4, T = 4}
local host_unpack, host_pack = string.unpack, string.pack
local function unpack32(fmt, s, pos)
  local res = table.pack(host_unpack(fmt, s, pos))
  local i, k, n = 1, 1, #fmt
  while i <= n and k < res.n do
    local c = fmt:sub(i, i)
    i = i + 1
    local size = SIZES[c]
    if size then
      local d = fmt:match("^%d+", i)
      if d and (c == "i" or c == "I") then size = tonumber(d); i = i + #d end
      local v, signed = res[k], c == c:lower()
      if size > 4 then
        if signed and (v < -2147483648 or v > 2147483647) or (not signed and (v < 0 or v > 4294967295)) then
          error(size .. "-byte integer does not fit into Lua Integer", 2)
        end
      end
      if not signed and size >= 4 and v > 2147483647 then v = v - 4294967296 end
      res[k], k = v, k + 1
    elseif c == "f" or c == "d" or c == "n" then
      res[k], k = host_unpack("<f", host_pack("<f", res[k])), k + 1
    elseif c == "c" then
      local d = fmt:match("^%d+", i); if d then i = i + #d end
      k = k + 1
    elseif c == "s" or c == "z" then
      local d = fmt:match("^%d+", i); if d then i = i + #d end
      k = k + 1
    elseif c == "!" or c == "X" then
      local d = fmt:match("^%d+", i); if d then i = i + #d end
    end
  end
  return table.unpack(res, 1, res.n)
end

-- the sandbox of one script: its own globals, the standard libraries, the bindings
return {
  u32 = u32,
  unpack32 = unpack32,
  make_env = function(b, lua32)
    local env = {}
    for _, k in ipairs(base_names) do env[k] = _G[k] end
    env.math, env.string, env.table, env.utf8 = copy(math), copy(string), copy(table), copy(utf8)
    if lua32 then env.string.unpack = unpack32 end
    -- require: modules from the SD card's APM/scripts/modules/ (lua_get_modules_path), loaded
    -- into this script's sandbox once each
    local loaded = {}
    env.require = function(name)
      if loaded[name] ~= nil then return loaded[name] end
      local src = b.read_module(name)
      if src == nil then error("module '" .. name .. "' not found", 2) end
      local fn, err = load(src, "@" .. name, "t", env)
      if not fn then error(err, 2) end
      local mod = fn(name)
      if mod == nil then mod = true end
      loaded[name] = mod
      return mod
    end
    env._G = env
    env.millis = function(...) if select('#', ...) ~= 0 then error("Got arguments, expected 0", 2) end; return u32(b.millis()) end
    env.mavlink = singleton("mavlink", {
      init = {2, b.mavlink_init}, register_rx_msgid = {1, b.register_rx_msgid},
      send_chan = {3, b.send_chan},
      receive_chan = {0, function()
        local m, c, t = b.receive_chan()
        if m == nil then return end
        return m, c, u32(t)
      end},
    })
    env.SRV_Channels = singleton("SRV_Channels", {
      set_output_pwm_chan_timeout = {3, b.set_output_pwm_chan_timeout},
      find_channel = {1, b.find_channel}, get_output_pwm = {1, b.get_output_pwm},
      get_emergency_stop = {0, b.get_emergency_stop},
    })
    env.arming = singleton("arming", {is_armed = {0, b.is_armed}})
    env.vehicle = singleton("vehicle", {get_mode = {0, b.get_mode}, set_mode = {1, b.set_mode},
                                        get_likely_flying = {0, b.get_likely_flying}})
    env.gcs = singleton("gcs", {send_text = {2, b.send_text}})
    env.param = singleton("param", {get = {1, b.param_get}})
    env.Motors_6DoF = singleton("Motors_6DoF", {add_motor = {9, b.add_motor}, init = {1, b.motors_init}})
    return env
  end,
  -- one run of fn in its own thread, limited to `limit` VM instructions (lua_scripts.cpp: the
  -- count hook sets overtime and raises; it then re-arms at every instruction so that a pcall
  -- in the script cannot swallow it). exact: count every instruction (for measuring).
  run = function(fn, limit, exact, ...)
    local co = coroutine.create(fn)
    local used = 0
    local function over()
      debug.sethook(co, over, "", 1)
      error("exceeded time limit", 0)
    end
    if exact then
      debug.sethook(co, function()
        used = used + 1
        if used > limit then over() end
      end, "", 1)
    else
      debug.sethook(co, over, "", limit)
    end
    local res = table.pack(coroutine.resume(co, ...))
    return used, table.unpack(res, 1, res.n)
  end,
  load = function(source, chunkname, env)
    local fn, err = load(source, chunkname, "t", env)
    return fn or false, err or false
  end,
}
"""

COPTER_MODE_NUMBERS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 9, 11, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28))


class BindingError(Exception):
    """What a binding's luaL_error / luaL_argerror raises inside the script."""


def _int(value, what: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BindingError(f"bad argument ({what}: number expected, got {type(value).__name__})")
    if isinstance(value, float):
        if not value.is_integer():
            raise BindingError(f"bad argument ({what}: number has no integer representation)")
        value = int(value)
    if not lo <= value <= hi:
        raise BindingError(f"bad argument ({what}: out of range)")
    return value


def _num(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BindingError(f"bad argument ({what}: number expected)")
    return float(value)


@dataclass
class Override:
    pwm: int
    set_ms: int
    expires_ms: float  # the override holds while now < expires_ms


@dataclass
class Script:
    name: str
    env: object
    fn: object = None  # what runs next (the chunk first)
    next_run_ms: int = 0
    state: str = "loaded"  # loaded | running | finished | stopped
    runs: int = 0
    max_instructions: int = 0


class _Bindings:
    """The binding functions one script calls (they know which script it is)."""

    def __init__(self, rt: "ArduPilotScripting", script: str):
        self.rt, self.script = rt, script

    # millis() (docs.lua: function millis() end)
    def millis(self):
        return self.rt.now_ms

    # mavlink:init(queue depth, id slots): lua_bindings.cpp lua_mavlink_init, allocated once
    def mavlink_init(self, depth, n):
        depth, n = _int(depth, "queue size", 0, 25), _int(n, "number of msgs", 0, 25)
        if self.rt._rx_depth is None:
            self.rt._rx_depth, self.rt._rx_slots = depth, n

    def register_rx_msgid(self, msgid):
        msgid = _int(msgid, "msgid", 0, (1 << 24) - 1)
        rt = self.rt
        if rt._rx_depth is None:
            raise BindingError("RX not initialized")
        if msgid in rt._rx_ids:
            return False
        if len(rt._rx_ids) >= rt._rx_slots:
            raise BindingError("no registrations free")
        rt._rx_ids.add(msgid)
        return True

    def receive_chan(self):
        rt = self.rt
        if rt._rx_depth is None:
            raise BindingError("RX not initialized")
        if not rt._rx_queue:
            return None
        msg, chan, t = rt._rx_queue.pop(0)
        return msg, chan, t

    def send_chan(self, chan, msgid, payload):
        chan = _int(chan, "chan", 0, self.rt.comm_buffers - 1)
        msgid = _int(msgid, "msgid", 0, (1 << 24) - 1)
        if chan >= self.rt.num_gcs:
            return None
        if msgid not in mavlink2.mavlink_map:
            raise BindingError(f"Unknown MAVLink message ID ({msgid})")
        self.rt.sent.append((self.rt.now_ms, chan, msgid, bytes(payload)))
        return True

    # SRV_Channels (SRV_Channels.cpp set_output_pwm_chan_timeout: the timeout counts main loops)
    def set_output_pwm_chan_timeout(self, chan, pwm, timeout_ms):
        rt = self.rt
        chan = _int(chan, "chan", 0, rt.num_servo_channels - 1)
        pwm = _int(pwm, "pwm", 0, 65535)
        timeout_ms = _int(timeout_ms, "timeout_ms", 0, 65535)
        rt.override_calls += 1
        if timeout_ms == 0:
            rt.overrides.pop(chan, None)  # "timeout_ms of zero will clear override of the channel"
            return None
        loop_us = 1e6 / rt.loop_rate_hz
        loops = math.ceil(timeout_ms * 1000.0 / loop_us)
        rt.overrides[chan] = Override(pwm, rt.now_ms, rt.now_ms + loops * loop_us / 1000.0)
        return None

    def find_channel(self, function):
        function = _int(function, "function", 0, 255)
        return self.rt._find_channel(function)

    def get_output_pwm(self, function):
        chan = self.rt._find_channel(_int(function, "function", 0, 255))
        if chan is None:
            return None
        return self.rt.output_pwm(chan)

    def get_emergency_stop(self):
        return bool(self.rt.emergency_stop)

    def is_armed(self):
        return bool(self.rt.armed)

    def get_mode(self):
        return int(self.rt.mode)

    def set_mode(self, mode):
        return self.rt._set_mode(_int(mode, "mode", 0, 255), self.script)

    def get_likely_flying(self):
        return bool(self.rt.likely_flying)

    def send_text(self, severity, text):
        severity = _int(severity, "severity", 0, 7)  # MAV_SEVERITY_EMERGENCY..DEBUG
        if not isinstance(text, (bytes, str)):
            raise BindingError("bad argument (text: string expected)")
        text = text.decode("utf-8", "replace") if isinstance(text, bytes) else text
        self.rt.texts.append((self.rt.now_ms, severity, text, self.script))

    def read_module(self, name):
        d = self.rt.modules_dir
        if d is None:
            return None
        name = name.decode() if isinstance(name, bytes) else str(name)
        for rel in (f"{name}.lua", os.path.join(name, "init.lua")):
            path = os.path.join(d, *rel.split("/"))
            if os.path.isfile(path):
                with open(path, "rb") as f:
                    return f.read()
        return None

    def param_get(self, name):
        if not isinstance(name, (bytes, str)):
            raise BindingError("bad argument (name: string expected)")
        name = name.decode() if isinstance(name, bytes) else name
        value = self.rt.params.get(name)
        return None if value is None else float(value)

    # Motors_6DoF (AP_MotorsMatrix_6DoF_Scripting.cpp add_motor / init)
    def add_motor(self, num, roll, pitch, yaw, throttle, forward, right, reversible, order):
        rt = self.rt
        num = _int(num, "motor_num", 0, rt.max_motors - 1)
        f = [_num(v, "factor") for v in (roll, pitch, yaw, throttle, forward, right)]
        if not isinstance(reversible, bool):
            raise BindingError("bad argument (reversible: boolean expected)")
        order = _int(order, "testing_order", 0, rt.max_motors)
        if rt.motors_initialised:
            return None  # "don't allow matrix to be changed after init"
        function = 33 + num if num < 8 else 82 + (num - 8)
        if rt._find_channel(function) is None:  # set_aux_channel_default
            key = f"SERVO{num + 1}_FUNCTION"
            if int(rt.params.get(key, 0)) == 0:
                rt.params[key] = function
        chan = rt._find_channel(function)
        if chan is None:
            rt.texts.append((rt.now_ms, 3, f"Motors: unable to setup motor {num}", self.script))
            return None
        # reversible: set_angle + set_trim_to_pwm_for(function, 1500); both then
        # set_output_min_max(function, get_pwm_output_min(), get_pwm_output_max()): MOT_PWM_MIN/MAX
        # when both are set and max > min, else the throttle channel's RC3_MIN/MAX
        lo, hi = rt.params.get("MOT_PWM_MIN", 0), rt.params.get("MOT_PWM_MAX", 0)
        if not (lo > 0 and hi > 0 and hi > lo):
            lo, hi = rt.params.get("RC3_MIN", 1100), rt.params.get("RC3_MAX", 1900)
        n = chan + 1
        rt.params[f"SERVO{n}_MIN"], rt.params[f"SERVO{n}_MAX"] = lo, hi
        if reversible:
            rt.params[f"SERVO{n}_TRIM"] = 1500
        rt.motor_factors[num] = {"roll": f[0], "pitch": f[1], "yaw": f[2], "throttle": f[3], "forward": f[4], "right": f[5], "reversible": reversible, "testing_order": order}
        return None

    def motors_init(self, expected):
        rt = self.rt
        expected = _int(expected, "expected_num_motors", 0, rt.max_motors)
        rt.motors_initialised = expected == len(rt.motor_factors)
        types = {3: 15, 4: 2, 6: 13, 8: 14, 10: 29, 12: 30}  # MAV_TYPE per motor count
        rt.mav_type = types.get(len(rt.motor_factors), 0) if rt.motors_initialised else 0
        return rt.motors_initialised


class ArduPilotScripting:
    def __init__(
        self,
        params: dict | None = None,
        *,
        system_id: int = 1,
        component_id: int = 1,
        loop_rate_hz: float = 400.0,
        vm_i_count: int = 10000,
        num_servo_channels: int = 16,
        max_motors: int = 12,
        num_gcs: int = 2,
        comm_buffers: int = 5,
        count_instructions: bool = False,
        lua_32bits: bool = True,
        modules_dir=None,
    ):
        self.params = dict(params or {})
        self.params.setdefault("SYSID_THISMAV", system_id)
        self.system_id, self.component_id = system_id, component_id
        self.loop_rate_hz = float(loop_rate_hz)
        self.vm_i_count = int(vm_i_count)
        self.num_servo_channels, self.max_motors = num_servo_channels, max_motors
        self.num_gcs, self.comm_buffers = num_gcs, comm_buffers
        self.count_instructions = count_instructions
        self.lua_32bits = lua_32bits  # string.unpack results as under LUA_32BITS (see _PRELUDE)
        self.modules_dir = None if modules_dir is None else os.fspath(modules_dir)  # APM/scripts/modules
        # vehicle state the simulator sets
        self.now_ms = 0
        self.armed = False
        self.mode = 0
        self.likely_flying = False
        self.emergency_stop = False
        self.mode_allowed = lambda mode: mode in COPTER_MODE_NUMBERS
        self.mixer_pwm: dict[int, int] = {}  # output -> PWM of ArduPilot's own mixer (the sim's)
        # what the scripts did
        self.overrides: dict[int, Override] = {}
        self.override_calls = 0
        self.motor_factors: dict[int, dict] = {}
        self.motors_initialised = False
        self.mav_type = 0
        self.mode_changes: list[tuple[int, int, bool, str]] = []  # (ms, mode, accepted, script)
        self.texts: list[tuple[int, int, str, str]] = []  # (ms, severity, text, script)
        self.errors: list[tuple[int, str, str]] = []  # (ms, script, message)
        self.sent: list[tuple[int, int, int, bytes]] = []
        self.delivery: dict[str, int] = {}
        self._rx_depth = self._rx_slots = None
        self._rx_ids: set[int] = set()
        self._rx_queue: list = []
        self.scripts: dict[str, Script] = {}
        self._lua = lua54.LuaRuntime(encoding=None, unpack_returned_tuples=True, register_eval=False)
        self._api = self._lua.execute(_PRELUDE, None, self._lua.table_from([n.encode() for n in _BASE]))

    # ---------------------------------------------------------------- scripts
    def load(self, name: str, source) -> Script:
        """Compile a script into its own sandbox; it first runs at the next run_until()."""
        if isinstance(source, str):
            source = source.encode("utf-8")
        env = self._api.make_env(_Bindings(self, name), self.lua_32bits)
        fn, err = self._api.load(source, b"@" + name.encode(), env)
        script = Script(name, env, fn, self.now_ms)
        if fn is False:
            script.state = "stopped"
            self._error(name, err.decode() if isinstance(err, bytes) else str(err))
        self.scripts[name] = script
        return script

    def load_dir(self, path) -> list[str]:
        """Every *.lua directly in path, in name order (sub-folders are not scanned)."""
        names = sorted(f for f in os.listdir(path) if f.endswith(".lua") and not f.startswith("."))
        for f in names:
            with open(os.path.join(path, f), "rb") as fh:
                self.load(f, fh.read())
        return names

    def run_until(self, t_ms: int) -> None:
        """Run every script whose time has come, each at its own due time, up to t_ms."""
        while True:
            due = [s for s in self.scripts.values() if s.state in ("loaded", "running") and s.next_run_ms <= t_ms]
            if not due:
                break
            s = min(due, key=lambda s: s.next_run_ms)
            self.now_ms = max(self.now_ms, s.next_run_ms)
            self._run(s)
        self.now_ms = max(self.now_ms, int(t_ms))

    def _run(self, s: Script) -> None:
        start = self.now_ms
        used, ok, *ret = self._api.run(s.fn, self.vm_i_count, self.count_instructions)
        s.runs += 1
        s.max_instructions = max(s.max_instructions, int(used))
        if not ok:
            err = ret[0] if ret else "error"
            self._error(s.name, err.decode("utf-8", "replace") if isinstance(err, bytes) else str(err))
            s.state = "stopped"
            return
        if len(ret) == 0:
            s.state = "finished"  # a one-shot script: removed silently
        elif len(ret) == 2:
            fn, delay = ret
            if not isinstance(delay, (int, float)) or isinstance(delay, bool):
                self._error(s.name, f"{s.name} did not return a delay")
                s.state = "stopped"
            elif self._lua.eval(b"type")(fn) != b"function":
                self._error(s.name, f"{s.name} did not return a function")
                s.state = "stopped"
            else:
                s.fn, s.next_run_ms, s.state = fn, start + int(delay), "running"
        else:
            self._error(s.name, f"{s.name} returned bad result count ({len(ret)})")
            s.state = "stopped"

    def _error(self, name: str, message: str) -> None:
        self.errors.append((self.now_ms, name, message))
        self.texts.append((self.now_ms, 2, message, name))  # MAV_SEVERITY_CRITICAL

    def script_global(self, script: str, name: str):
        return self.scripts[script].env[name.encode()]

    def bridge_counts(self, script: str = "hexa_offboard_bridge.lua") -> dict:
        """The bridge's refusal counts and stats (its own sandbox global `hexa_bridge`)."""
        hb = self.script_global(script, "hexa_bridge")
        out = {}
        for part in (b"counts", b"stats"):
            for k, v in hb[part].items():
                out[k.decode()] = v.decode() if isinstance(v, bytes) else v
        return out

    # ---------------------------------------------------------------- MAVLink in
    def deliver(self, frame: bytes, chan: int = 0) -> str:
        """A wire frame arriving on MAVLink channel `chan`, handled as GCS_MAVLINK does before
        scripting sees it: parsed and CRC-checked (bad frames never reach scripts), routed (a
        message for another system or component is not processed here, MAVLink_routing.cpp),
        then queued as mavlink_message_t bytes if a script registered its id and the queue has
        room (a full queue drops the new message). Returns what happened."""
        try:
            fields = parse_frame(frame)
        except FrameError:
            return self._count("bad_frame")
        if fields["sysid"] == self.system_id and fields["compid"] == self.component_id:
            return self._count("own")
        tsys, tcomp = targets(fields)
        if tsys is not None and (tsys not in (0, self.system_id) or (tcomp is not None and tcomp not in (0, self.component_id))):
            return self._count("not_for_us")
        return self.push_message_t(message_t(fields), chan, fields["msgid"])

    def deliver_datagram(self, data: bytes, chan: int = 0) -> list[str]:
        """Every frame of one datagram, in order (frames are delimited by their own lengths; an
        incomplete tail is counted `bad_frame`)."""
        data, out, i = bytes(data), [], 0
        while i < len(data):
            if data[i] == 0xFD and i + 1 < len(data):
                size = 12 + data[i + 1] + (13 if i + 2 < len(data) and data[i + 2] & 0x01 else 0)
            elif data[i] == 0xFE and i + 1 < len(data):
                size = 8 + data[i + 1]
            else:
                out.append(self._count("bad_frame"))
                break
            out.append(self.deliver(data[i : i + size], chan))
            i += size
        return out

    def push_message_t(self, raw: bytes, chan: int = 0, msgid: int | None = None) -> str:
        """Queue struct bytes directly (tests: what another firmware might hand over)."""
        if msgid is None:
            msgid = int.from_bytes(bytes(raw[9:12]), "little") if len(raw) >= 12 else -1
        if self._rx_depth is None or msgid not in self._rx_ids:
            return self._count("not_registered")
        if len(self._rx_queue) >= self._rx_depth:
            return self._count("queue_full")
        self._rx_queue.append((bytes(raw), chan, self.now_ms % (1 << 32)))
        return self._count("queued")

    def _count(self, what: str) -> str:
        self.delivery[what] = self.delivery.get(what, 0) + 1
        return what

    # ---------------------------------------------------------------- outputs and modes
    def _find_channel(self, function: int):
        for n in range(1, self.num_servo_channels + 1):
            if int(self.params.get(f"SERVO{n}_FUNCTION", 0)) == function:
                return n - 1
        return None

    def motor_channel(self, motor: int):
        """Output (from 0) of motor `motor` (from 0), or None."""
        return self._find_channel(33 + motor if motor < 8 else 82 + motor - 8)

    def active_overrides(self, now_ms: float | None = None) -> dict[int, int]:
        now = self.now_ms if now_ms is None else now_ms
        return {c: o.pwm for c, o in self.overrides.items() if now < o.expires_ms}

    def output_pwm(self, chan: int, now_ms: float | None = None):
        """What output `chan` sends: a running override, else ArduPilot's own (mixer_pwm)."""
        o = self.overrides.get(chan)
        now = self.now_ms if now_ms is None else now_ms
        if o is not None and now < o.expires_ms:
            return o.pwm
        return self.mixer_pwm.get(chan)

    def _set_mode(self, mode: int, script: str) -> bool:
        ok = mode == self.mode or bool(self.mode_allowed(mode))
        self.mode_changes.append((self.now_ms, mode, ok, script))
        if ok:
            self.mode = mode
        return ok
