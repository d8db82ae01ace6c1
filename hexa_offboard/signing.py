"""MAVLink 2 message signing for both ends of a link (the service and the simulator).

    cfg = signing_from_section(sec.section("signing", {}), base_dir)   # YAML -> SigningConfig
    session = apply_signing(mav, cfg, time.time())   # sign outgoing, check incoming on `mav`
    session.attach(other_mav)                         # more MAVLink objects, one replay state
    session.advance_clock(time.time())                # now and then: keep the timestamp current
    session.counters.as_dict()                        # unsigned_rejected, bad_signature, replayed, ...

The key is 32 bytes, read from a file (`key_file`) or an environment variable (`key_env`) as
64 hex digits or as base64 (44 characters); it never appears in a message, repr or log: only
its fingerprint does (see SecretKey). `generate_key_file(path)` writes a fresh one (mode 0600).

Incoming packets (pymavlink with `robust_parsing = True`): a packet that fails the checks comes
out of `parse_buffer` as a MAVLink_bad_data whose reason is "Invalid signature"
(`is_signing_rejection(msg)`); without robust parsing pymavlink raises MAVError instead. The
session classifies each rejection itself, because pymavlink does not:

* pymavlink records a stream's timestamp before it checks the signature, so one forged packet
  with a future timestamp would lock the real sender out (every later packet "replayed"). Here
  a timestamp is recorded only after the signature verified.
* pymavlink returns messages with an id it does not know *before* any signature check; here they
  are checked like every other packet.
* allow_unsigned accepts packets that carry no signature. A packet that carries a wrong one is
  always rejected (pymavlink and the C library would let the unsigned-callback rescue it).

Replay protection follows the MAVLink 2 rules: per stream (link id, system id, component id) a
timestamp must be newer than the last accepted one; a new stream's first timestamp may be at
most one minute behind our own (older ones are counted as `replayed` too).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import os
import secrets
import sys
import tempfile
import weakref
from dataclasses import dataclass, fields

from hexa_offboard.errors import ConfigError
from hexa_offboard.schema import Computed, Group, Key
from hexa_offboard.yamlcheck import Section

SIGNING_EPOCH_UNIX = 1420070400  # 2015-01-01 00:00:00 UTC: zero of the signing timestamp
TIMESTAMP_UNITS_PER_S = 100_000  # the timestamp counts 10 us units
NEW_STREAM_WINDOW = 60 * TIMESTAMP_UNITS_PER_S  # a new stream may start this far behind our clock
KEY_BYTES = 32
REJECTED_REASON = "Invalid signature"  # pymavlink's MAVLink_bad_data.reason for every rejection
_SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED
_V2_MAGIC = 0xFD


def signing_timestamp(now_unix: float) -> int:
    """Unix time (s) -> MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return max(0, int((now_unix - SIGNING_EPOCH_UNIX) * TIMESTAMP_UNITS_PER_S))


class SecretKey:
    """32 key bytes that do not print: repr/str show a fingerprint only.

    The fingerprint (8 hex digits of a domain-separated SHA-256) lets an operator check that two
    ends hold the same key; it tells an attacker less than one signed packet on the wire does.
    """

    __slots__ = ("_key",)

    def __init__(self, key: bytes):
        if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
            raise ValueError(f"a MAVLink signing key is {KEY_BYTES} bytes")
        self._key = bytes(key)

    def reveal(self) -> bytes:
        """The key bytes, for handing to pymavlink and nothing else."""
        return self._key

    @property
    def fingerprint(self) -> str:
        return hashlib.sha256(b"hexa-offboard signing key fingerprint\0" + self._key).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SecretKey(fingerprint={self.fingerprint})"

    __str__ = __repr__

    def __eq__(self, other) -> bool:
        return isinstance(other, SecretKey) and hmac.compare_digest(self._key, other._key)

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):  # pickling would write the key out
        raise TypeError("a SecretKey cannot be pickled")


@dataclass(frozen=True)
class SigningConfig:
    """`enabled` false: no signing at all (unsigned out, everything in accepted)."""

    enabled: bool = False
    key: SecretKey | None = None
    key_source: str = ""  # where the key came from, for messages: "key_file PATH" / "key_env NAME"
    allow_unsigned: bool = False  # accept packets without a signature (wrong ones never)
    link_id: int = 0  # our link id in outgoing signatures (0..255)

    def __post_init__(self):
        if self.enabled and not isinstance(self.key, SecretKey):
            raise ValueError("SigningConfig: enabled signing needs a SecretKey")
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise ValueError("SigningConfig: link_id must be 0..255")

    def describe(self) -> str:
        """One line for banners and logs (never the key)."""
        if not self.enabled:
            return "signing off"
        unsigned = "unsigned accepted" if self.allow_unsigned else "unsigned rejected"
        return f"signing on (key {self.key.fingerprint} from {self.key_source}, link id {self.link_id}, {unsigned})"


# ---------------------------------------------------------------------------------- keys


def parse_key_text(text: str) -> bytes:
    """64 hex digits or base64 of 32 bytes (surrounding whitespace ignored) -> key bytes.

    Raises ValueError with a message that says what was expected, never what was found.
    """
    text = "".join(text.split())
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text)
        except ValueError:
            raise ValueError(f"{2 * KEY_BYTES} characters but not all hex digits") from None
    try:
        key = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        key = None
    if key is None or len(key) != KEY_BYTES:
        raise ValueError(
            f"expected a {KEY_BYTES}-byte key as {2 * KEY_BYTES} hex digits or base64 "
            f"({len(base64.b64encode(bytes(KEY_BYTES)))} characters); found {len(text)} characters"
        )
    return key


def _checked_key(raw: bytes) -> SecretKey:
    if not any(raw):
        raise ValueError("the key is all zeros, which MAVLink's SETUP_SIGNING uses to mean 'signing off'")
    return SecretKey(raw)


def read_key_file(path: str) -> SecretKey:
    """Read a key file; ValueError names the problem (never the content)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError(f"{path}: file not found") from None
    except PermissionError:
        raise ValueError(f"{path}: not readable (permission denied)") from None
    if not os.path.isfile(path):
        raise ValueError(f"{path}: not a regular file")
    if os.name == "posix" and st.st_mode & 0o077:
        # Like ssh with private keys: a key others can read is no secret.
        raise ValueError(f"{path}: other users can access it (mode {st.st_mode & 0o777:04o}); run: chmod 600 {path}")
    try:
        with open(path, "rb") as fh:
            data = fh.read(4096)
    except PermissionError:
        raise ValueError(f"{path}: not readable (permission denied)") from None
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not text; expected {2 * KEY_BYTES} hex digits or base64") from None
    try:
        return _checked_key(parse_key_text(text))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def read_key_env(name: str, environ=None) -> SecretKey:
    environ = os.environ if environ is None else environ
    text = environ.get(name)
    if text is None:
        raise ValueError(f"environment variable {name} is not set")
    if not text.strip():
        raise ValueError(f"environment variable {name} is empty")
    try:
        return _checked_key(parse_key_text(text))
    except ValueError as exc:
        raise ValueError(f"environment variable {name}: {exc}") from None


def generate_key_file(path: str, overwrite: bool = False) -> SecretKey:
    """Write a new random key (64 hex digits, mode 0600) to `path` and return it.

    An existing file is kept (ConfigError) unless overwrite=True, which replaces it atomically.
    """
    path = os.fspath(path)
    key = SecretKey(secrets.token_bytes(KEY_BYTES))
    if os.path.exists(path) and not overwrite:
        raise ConfigError("file exists; refusing to overwrite a key (pass overwrite to replace it)", source=path)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".key-", dir=folder)  # created 0600
        try:
            with os.fdopen(fd, "w", encoding="ascii") as fh:
                fh.write(key.reveal().hex() + "\n")
            if overwrite:
                os.replace(tmp, path)
            else:
                os.link(tmp, path)  # fails if someone created `path` meanwhile
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except FileExistsError:
        raise ConfigError("file exists; refusing to overwrite a key", source=path) from None
    except OSError as exc:
        raise ConfigError(f"cannot write the key file: {exc.strerror or exc}", source=path) from None
    return key


# -------------------------------------------------------------------------------- config


def _check_signing_keys(v, where, ctx):
    if v["key_file"] is not None and v["key_env"] is not None:
        raise where("key_env", "give key_file or key_env, not both")
    if v["key_env"] is not None and not v["key_env"]:
        raise where("key_env", "expected the name of an environment variable")
    if v["key_file"] is not None and not v["key_file"]:
        raise where("key_file", "expected a path to a key file")
    if v["enabled"] and v["key_file"] is None and v["key_env"] is None:
        raise where(None, "signing is enabled but no key is given: set key_file or key_env")


# The keys of a `signing:` section (the service's link.signing, the simulator's simulator.signing).
SIGNING_KEYS = Group("SigningKeys", "signing", (
    Key.string("key_file", None, doc="the 32-byte key in a file: relative to the YAML, 64 hex digits or base64; never printed or logged, only its fingerprint"),
    Key.string("key_env", None, doc="or in this environment variable"),
    Key.boolean("enabled", Computed(lambda v: v["key_file"] is not None or v["key_env"] is not None, "true when a key is given"), doc="sign every frame we send; refuse and count unsigned, wrongly signed and replayed frames (`summary.json` -> `signing`)"),
    Key.boolean("allow_unsigned", False, doc="accept frames that carry no signature (a wrong one never)"),
    Key.integer("link_id", 0, ge=0, le=255, doc="our link id in signatures"),
), checks=(_check_signing_keys,))


def signing_from_section(sec: Section, base_dir: str | None = None, environ=None) -> SigningConfig:
    """Read a `signing:` section (SIGNING_KEYS): enabled, key_file | key_env, allow_unsigned, link_id.

    `enabled` defaults to whether a key is given (a key nobody uses would be a silent mistake);
    `enabled: false` switches signing off while keeping the key settings. A relative key_file is relative to `base_dir` (the YAML file's folder; default: the folder of
    sec.source if that is a file, else the working directory). `~` is expanded. The key is read
    only when enabled. Errors are ConfigErrors naming the key (never its value).
    """
    k = SIGNING_KEYS.read(sec)
    key_file, key_env, enabled, allow_unsigned, link_id = k.key_file, k.key_env, k.enabled, k.allow_unsigned, k.link_id
    if not enabled:
        return SigningConfig(allow_unsigned=allow_unsigned, link_id=link_id)
    if key_file is not None:
        if base_dir is None:
            base_dir = os.path.dirname(os.path.abspath(sec.source)) if os.path.isfile(sec.source) else os.getcwd()
        path = os.path.expanduser(key_file)
        path = path if os.path.isabs(path) else os.path.join(base_dir, path)
        try:
            key = read_key_file(path)
        except ValueError as exc:
            raise sec.error("key_file", str(exc)) from None
        source = f"key_file {path}"
    else:
        try:
            key = read_key_env(key_env, environ)
        except ValueError as exc:
            raise sec.error("key_env", str(exc)) from None
        source = f"key_env {key_env}"
    return SigningConfig(True, key, source, allow_unsigned, link_id)


# ------------------------------------------------------------------------------ counters


@dataclass
class SigningCounters:
    signed_accepted: int = 0  # verified signature, fresh timestamp
    unsigned_accepted: int = 0  # no signature, let in by allow_unsigned
    unsigned_rejected: int = 0  # no signature (or MAVLink 1), refused
    bad_signature: int = 0  # a signature that does not verify with our key
    replayed: int = 0  # verified, but not newer than the stream's last (or a stale new stream)

    @property
    def rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature + self.replayed

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def is_signing_rejection(msg) -> bool:
    """True for what robust parsing returns in place of a packet the signing checks refused."""
    return msg.get_type() == "BAD_DATA" and getattr(msg, "reason", None) == REJECTED_REASON


# ------------------------------------------------------------------------------- session


class SigningSession:
    """The signing state of one endpoint: key, per-stream replay state, rejection counters.

    Attach every MAVLink object that sends or parses for this endpoint (an encoder and a parser,
    or a parser made anew after an error): they share the replay state, so a fresh parser does
    not reopen a replay window. A disabled config makes attach() a no-op.
    """

    def __init__(self, cfg: SigningConfig, now_unix: float, counters: SigningCounters | None = None):
        self.cfg = cfg
        self.counters = counters if counters is not None else SigningCounters()
        self._key = cfg.key.reveal() if cfg.enabled else b""
        self._keyed = hashlib.sha256(self._key)  # the key absorbed once: each check copies it (~0.35 us less a frame)
        self._streams: dict[tuple[int, int, int], int] = {}  # (link id, sysid, compid) -> last timestamp
        self._clock = signing_timestamp(now_unix)
        self._attached: weakref.WeakSet = weakref.WeakSet()
        self._signature_failed = False  # set by the check, read by the unsigned callback right after

    @property
    def enabled(self) -> bool:
        return self.cfg.enabled

    def __repr__(self) -> str:
        return f"SigningSession({self.cfg.describe()}, {self.counters.as_dict()})"

    def attach(self, mav, link_id: int | None = None):
        """Configure `mav` (a pymavlink MAVLink object): outgoing packets signed with our link id
        (or `link_id`), incoming ones checked by this session. Returns `mav`."""
        if not self.cfg.enabled:
            return mav
        link_id = self.cfg.link_id if link_id is None else link_id
        if not 0 <= link_id <= 255:
            raise ValueError("link_id must be 0..255")
        s = mav.signing
        s.secret_key = self._key
        s.sign_outgoing = True
        s.link_id = link_id
        s.timestamp = max(s.timestamp, self._clock)
        s.allow_unsigned_callback = self._allow_unsigned
        ref = weakref.ref(mav)  # no cycle mav -> closure -> mav
        dialect = sys.modules[type(mav).__module__]
        mav.check_signature = lambda msgbuf, sysid, compid: self._check(ref(), msgbuf, sysid, compid)
        mav.decode = lambda msgbuf: self._decode(ref(), dialect, msgbuf)
        self._attached.add(mav)
        return mav

    def advance_clock(self, now_unix: float) -> None:
        """Raise our timestamp to the wall clock (it never goes back). Call it now and then (e.g.
        once a second): pymavlink only adds 1 per packet sent, which falls behind real time."""
        t = signing_timestamp(now_unix)
        if t > self._clock:
            self._clock = t
        for mav in list(self._attached):
            if mav.signing.timestamp < self._clock:
                mav.signing.timestamp = self._clock

    # -- called by pymavlink from inside parse_buffer -------------------------------------
    def _check(self, mav, msgbuf, sysid: int, compid: int) -> bool:
        """Replaces MAVLink.check_signature: verify first, then the timestamp rules."""
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        h = self._keyed.copy()  # = sha256(key + frame up to the signature), without the concatenation
        h.update(msgbuf[:-6])
        digest = h.digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self.counters.bad_signature += 1
            self._signature_failed = True
            return False
        stream = (link_id, sysid, compid)
        last = self._streams.get(stream)
        fresh = timestamp > last if last is not None else timestamp + NEW_STREAM_WINDOW >= self._clock
        if not fresh:
            self.counters.replayed += 1
            self._signature_failed = True
            return False
        self._streams[stream] = timestamp
        if timestamp > self._clock:
            self._clock = timestamp  # the spec: our timestamp follows the newest accepted one
        if mav is not None and mav.signing.timestamp < timestamp:
            mav.signing.timestamp = timestamp
        self.counters.signed_accepted += 1
        return True

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        """pymavlink's allow_unsigned_callback; it also runs after a failed signature check."""
        if self._signature_failed:
            self._signature_failed = False
            return False
        if self.cfg.allow_unsigned:
            self.counters.unsigned_accepted += 1
            return True
        self.counters.unsigned_rejected += 1
        return False

    # -- called by receivers that parse frames themselves (hexa_offboard.mavlink.fastpath) -----
    def check_frame(self, mav, frame, sysid: int, compid: int) -> bool:
        """A signed frame whose CRC is good: the same verdict and counters as pymavlink's parse
        with this session attached (signature, then the stream's timestamp; a failure is never
        rescued by allow_unsigned)."""
        ok = self._check(mav, frame, sysid, compid)
        self._signature_failed = False
        return ok

    def accept_unsigned(self, mav, msg_id: int) -> bool:
        """An unsigned frame whose CRC is good: allowed only with allow_unsigned (counted)."""
        self._signature_failed = False
        return self._allow_unsigned(mav, msg_id)

    def _decode(self, mav, dialect, msgbuf):
        """MAVLink.decode plus the signature rules for message ids the dialect does not know."""
        self._signature_failed = False
        msg = type(mav).decode(mav, msgbuf)
        if isinstance(msg, dialect.MAVLink_unknown):
            signed = msgbuf[0] == _V2_MAGIC and msgbuf[2] & _SIGNED_FLAG
            if msgbuf[0] == _V2_MAGIC:
                src, msg_id = (msgbuf[5], msgbuf[6]), msgbuf[7] | msgbuf[8] << 8 | msgbuf[9] << 16
            else:
                src, msg_id = (msgbuf[3], msgbuf[4]), msgbuf[5]
            ok = self._check(mav, msgbuf, *src) if signed else self._allow_unsigned(mav, msg_id)
            self._signature_failed = False
            if not ok:
                raise dialect.MAVError(REJECTED_REASON)
        return msg


def apply_signing(mav, cfg: SigningConfig, now_unix: float, counters: SigningCounters | None = None) -> SigningSession:
    """Sign `mav`'s outgoing packets and check its incoming ones per `cfg`; returns the session
    (attach more MAVLink objects to it to share the replay state and counters)."""
    session = SigningSession(cfg, now_unix, counters)
    session.attach(mav)
    return session
