"""MAVLink 2 message signing on the programs' links, over pymavlink's own
(mavlink.io/en/guide/message_signing.html).

pymavlink signs outgoing frames and checks incoming ones (SHA-256 over the
key and the frame, a 48-bit timestamp in 10 us units since 2015, the
(link id, system, component) streams whose timestamps must increase).  The
spec leaves to the program what this module adds:

- the **key** comes from a file of 64 hex digits (the 32-byte secret), mode
  0600, never printed: :func:`load_key`, :func:`write_key`; a MAVProxy
  passphrase gives the same key as MAVProxy's ``signing setup`` would
  (:func:`key_from_passphrase`);
- the **timestamp** survives a restart: :class:`TimestampStore` keeps on disk
  a reservation ahead of every timestamp used, so a program killed with
  SIGKILL and restarted never signs with a timestamp its peers have already
  seen (the spec asks for the stored value to be written at least once a
  minute and for a start at the greater of it and the clock);
- **which unsigned messages** are accepted (none but RADIO_STATUS, as
  ArduPilot does) and **what was refused and why** (:class:`LinkSigning`:
  unsigned, bad signature, replayed), for the STATUSTEXT reports.

One defect of pymavlink's check is worked around here (see
:meth:`LinkSigning._check_signature`): it records a stream's timestamp before
it verifies the signature, so one forged frame with a far-future timestamp
would make every later genuine frame of that stream look replayed.
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import os
import secrets
import stat
import time
from pathlib import Path

from uuv_core.atomic import atomic_write
from uuv_core.config import ConfigError, Section
from uuv_core.mavlink.link import mavlink

__all__ = ["SigningSettings", "Signing", "LinkSigning", "TimestampStore", "load_key", "write_key", "generate_key",
           "key_from_passphrase", "key_fingerprint", "link_key", "wall_timestamp", "describe", "describe_short",
           "KEY_BYTES", "GCS_LINK", "SIM_LINK", "REASONS"]

KEY_BYTES = 32
#: the signing epoch, 1 January 2015 00:00 UTC, in Unix seconds
EPOCH_2015 = 1420070400
#: timestamp units per second (10 us)
TICKS_PER_SECOND = 100_000
#: timestamps are 48 bits on the wire
MAX_TIMESTAMP = 1 << 48
#: how far ahead of this machine's clock (or of our own timestamp, when that
#: is ahead: lockstep signs tens of thousands of frames a second, each one
#: tick) a peer's timestamp may be: pymavlink
#: adopts any accepted timestamp as its own, so one absurd one (a peer with a
#: wrong clock, a store edited by hand) would spread to every program and
#: towards the 48-bit wrap; a day covers any clock skew and fast link
MAX_FUTURE = 24 * 3600 * 100_000
#: how far behind our timestamp a *new* stream may start: pymavlink's (and the
#: C library's) one minute; older is refused as a replay
NEW_STREAM_WINDOW = 60 * TICKS_PER_SECOND
#: defaults where a program has no [signing] table (uuv-gcs): those of
#: configs/autopilot.toml, whose comments give the reasons
DEFAULT_RESERVE = 10.0
DEFAULT_REPORT_INTERVAL = 5.0
DEFAULT_ALLOW_UNSIGNED = ("RADIO_STATUS",)
#: refusal reasons, as counted and reported
UNSIGNED, BAD_SIGNATURE, REPLAYED, FUTURE = "unsigned", "bad signature", "replayed", "future"
REASONS = (UNSIGNED, BAD_SIGNATURE, REPLAYED, FUTURE)


def wall_timestamp(now: float | None = None) -> int:
    """The signing timestamp of the wall clock (10 us units since 2015)."""
    now = time.time() if now is None else now
    return int(max(0.0, now - EPOCH_2015) * TICKS_PER_SECOND)


# -- the key ---------------------------------------------------------------
def key_from_passphrase(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup PASSPHRASE`` uses: SHA-256 of it."""
    if not passphrase:
        raise ValueError("the passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_fingerprint(key: bytes) -> str:
    """Eight hex digits that tell two keys apart in a log without revealing
    either (a domain-separated SHA-256, not the key's own hash)."""
    return hashlib.sha256(b"uuv-signing-fingerprint:" + key).hexdigest()[:8]


def write_key(path: str | Path, key: bytes) -> Path:
    """Write ``key`` as 64 hex digits to a new file readable by its owner only."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(key.hex() + "\n")
    return path


def generate_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def load_key(path: str | Path) -> bytes:
    """The key in ``path`` (64 hex digits, whitespace ignored), with errors that
    name the file but never show its contents.  Like ssh, a key file others
    may read is refused: a key that leaked signs for anyone."""
    path = Path(path)
    try:
        info = path.stat()
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise ConfigError(f"signing key {path}: no such file (make one: uuv-gcs signing keygen {path})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"signing key {path}: cannot read it ({type(exc).__name__})") from None
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"signing key {path}: others may read it (mode {stat.S_IMODE(info.st_mode):04o}); "
                          f"chmod 600 {path}")
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ConfigError(f"signing key {path}: not hex digits") from None
    if len(key) != KEY_BYTES:
        raise ConfigError(f"signing key {path}: {len(key)} bytes, a key is {KEY_BYTES} (64 hex digits)")
    if not any(key):
        # SETUP_SIGNING's all-zero key means "signing off"
        raise ConfigError(f"signing key {path}: all zeros, which MAVLink reads as signing off")
    return key


#: the two purposes of a link (Signing.link)
GCS_LINK, SIM_LINK = "gcs", "sim"


def link_key(key: bytes, purpose: str) -> bytes:
    """The key a link of ``purpose`` signs with.  Ground-station links use the
    key itself; the simulator link a key derived from it (SHA-256 with a
    label), so that telemetry signed for a ground station can never be
    replayed into the simulator as a thrust command, nor the reverse."""
    if purpose == GCS_LINK:
        return key
    if purpose == SIM_LINK:
        return hashlib.sha256(b"uuv-signing simulator link:" + key).digest()
    raise ValueError(f"unknown link purpose {purpose!r}")


# -- the timestamp on disk -------------------------------------------------
class TimestampStore:
    """The last signing timestamp, kept in a small file across restarts.

    The file holds a *reservation*: a value ahead of every timestamp this
    program has signed with or accepted.  When the links' timestamps come
    within half a reservation of it, a new one is written (atomically:
    temporary file, fsync, rename).  A restarted program starts at the
    greater of the reservation and the clock, so even after SIGKILL it never
    reuses a timestamp, which its peers would refuse as a replay.
    """

    def __init__(self, path: str | Path, reserve_ticks: int):
        if reserve_ticks < 2:
            raise ValueError("the reservation must be at least 2 ticks")
        self.path = Path(path)
        self.reserve_ticks = int(reserve_ticks)
        self.reserved = 0
        self.writes = 0
        self.error: str | None = None  #: why the last write failed, if it did

    def _load(self) -> tuple[int, int]:
        """(reservation, used) as stored; (0, 0) when there is no file yet.
        The file is "RESERVATION USED": the first is ahead of every timestamp
        used, the second the newest known used when it was written (one
        number alone stands for both)."""
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return 0, 0
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"signing timestamp {self.path}: cannot read it ({type(exc).__name__})") from None
        parts = text.split()
        if not 1 <= len(parts) <= 2 or not all(x.isdigit() and int(x) < MAX_TIMESTAMP for x in parts):
            # (its contents are never shown: it might be the key file given by mistake)
            raise ConfigError(f"signing timestamp {self.path}: not a 48-bit timestamp")
        return int(parts[0]), int(parts[-1])

    def read(self) -> int:
        """The stored reservation (0 when there is no file yet)."""
        return self._load()[0]

    def used(self) -> int:
        """The newest timestamp known used when the file was last written: no
        genuine frame of a stream new to a restarted program is older."""
        return self._load()[1]

    def start(self, now: int | None = None) -> int:
        """The first timestamp to sign with, reserving ahead of it on disk."""
        first = max(self.read(), wall_timestamp() if now is None else now)
        try:
            self._write(first + self.reserve_ticks, first)
        except OSError as exc:
            raise ConfigError(f"signing timestamp {self.path}: cannot write it ({exc.strerror})") from None
        return first

    def advance(self, timestamp: int) -> None:
        """Note that ``timestamp`` has been used; renew the reservation when due.

        A failed write (disk full, file made read-only) never stops a link:
        it is kept in ``error`` and retried at the next call."""
        if timestamp > self.reserved - self.reserve_ticks // 2:
            try:
                self._write(timestamp + self.reserve_ticks, timestamp)
                self.error = None
            except (OSError, ConfigError) as exc:
                self.error = f"signing timestamp {self.path}: cannot store it ({exc})"

    def finish(self, last_used: int) -> None:
        """A clean exit: store the last timestamp used (+1) instead of the
        reservation, so that short runs (a ``uuv-gcs`` command each) do not
        push the timestamps ahead of the clock by a reservation each."""
        try:
            self._write(last_used + 1, last_used, forward_only=False)
        except (OSError, ConfigError) as exc:
            self.error = f"signing timestamp {self.path}: cannot store it ({exc})"

    def _write(self, value: int, used: int, forward_only: bool = True) -> None:
        if forward_only:
            # programs that share the file (two ground stations with one key)
            # only ever move it forward
            stored, stored_used = self._load()
            value, used = max(value, stored), max(used, stored_used)
        value = min(value, MAX_TIMESTAMP - 1)
        used = min(used, value)
        atomic_write(self.path, f"{value} {used}\n".encode("ascii"))  # temporary, fsync, rename
        self.reserved = value
        self.writes += 1


# -- one link ----------------------------------------------------------------
class LinkSigning:
    """Signing on one link: pymavlink's :class:`MAVLinkSigning` state, shared
    by the link's sender and its parser(s), and the count of what was refused.

    ``rejected`` counts (reason, message name) pairs; ``reported`` is how many
    refusals :meth:`Signing.report` has already told about.
    """

    def __init__(self, name: str, key: bytes, link_id: int, timestamp: int, allow_unsigned: frozenset[int],
                 streams: dict | None = None, floor: int = 0):
        self.name = name
        self.state = mavlink.MAVLinkSigning()
        self.state.secret_key = key
        self.state.link_id = link_id
        self.state.timestamp = timestamp
        self.state.sign_outgoing = True
        self.state.allow_unsigned_callback = self._allow_unsigned
        if streams is not None:
            # one table for all of a program's links: a frame seen on one
            # link must not be new (and so accepted) on another
            self.state.stream_timestamps = streams
        #: a new stream must start at or after this (the newest timestamp the
        #: previous run stored as used): frames captured before a restart stay
        #: refused, but for those of its last seconds (at most half a
        #: reservation) after a SIGKILL
        self.floor = floor
        self.allow_unsigned = allow_unsigned
        self.rejected: collections.Counter = collections.Counter()
        self.reported = 0
        self._failure: str | None = None  # why the frame being decoded failed its signature check

    def install(self, mav) -> None:
        """Sign what ``mav`` sends and check what it parses, with this state."""
        mav.signing = self.state
        original = mav.check_signature

        def check_signature(msgbuf, src_system, src_component):
            return self._check_signature(original, msgbuf, src_system, src_component)

        mav.check_signature = check_signature

    def _check_signature(self, original, msgbuf, src_system: int, src_component: int) -> bool:
        stream = (msgbuf[-13], src_system, src_component)
        streams = self.state.stream_timestamps
        previous = streams.get(stream)
        stamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        self._failure = None
        if stamp > max(wall_timestamp(), self.state.timestamp) + MAX_FUTURE:
            self._failure = FUTURE  # refused before pymavlink could adopt it
            return False
        if previous is None and stamp < self.floor:
            self._failure = REPLAYED  # older than anything before our restart
            return False
        if original(msgbuf, src_system, src_component):
            return True
        # pymavlink stores the stream's timestamp before it compares the
        # signatures: a forged frame must not move it, or one forgery with a
        # late timestamp would make every genuine frame after it look old
        if previous is None:
            streams.pop(stream, None)
        else:
            streams[stream] = previous
        stale = stamp <= previous if previous is not None else stamp + NEW_STREAM_WINDOW < self.state.timestamp
        self._failure = REPLAYED if stale else BAD_SIGNATURE
        return False

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        # pymavlink asks this for unsigned frames and for frames whose
        # signature failed; only the first kind may be let through
        failure, self._failure = self._failure, None
        if failure is None and msg_id in self.allow_unsigned:
            return True
        kind = mavlink.mavlink_map.get(msg_id)
        self.rejected[(failure or UNSIGNED, kind.msgname if kind else f"id {msg_id}")] += 1
        return False

    def accepts(self, msg) -> bool:
        """Whether a parsed message passed the signature check.  pymavlink
        returns a message of an unknown id before any check (MAVLink_unknown),
        so that is refused here, like an unsigned one not on the list."""
        if msg.get_signed():  # pymavlink's: the signature was checked and good
            return True
        if not isinstance(msg, mavlink.MAVLink_unknown) and msg.get_msgId() in self.allow_unsigned:
            return True
        self.rejected[(UNSIGNED, msg.get_type())] += 1
        return False

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def counts(self) -> dict[str, int]:
        """Refusals by reason."""
        out = dict.fromkeys(REASONS, 0)
        for (reason, _), count in self.rejected.items():
            out[reason] += count
        return out

    def refresh(self, now: int) -> None:
        """Keep the outgoing timestamp at or after the clock (the spec: it is
        a time; pymavlink only counts sent frames, so alone it falls behind,
        and a restarted peer would then refuse the link as a stale stream)."""
        if self.state.timestamp < now:
            self.state.timestamp = now


# -- the program's settings and links ---------------------------------------
@dataclasses.dataclass(frozen=True)
class SigningSettings:
    """The ``[signing]`` table (configs/autopilot.toml, configs/sim.toml)."""

    key_file: str  #: "" = signing off
    timestamp_file: str  #: "" = next to the key, KEY_FILE.PROGRAM.timestamp
    links: tuple[str, ...]  #: which of the program's links sign (the autopilot: "gcs", "sim")
    allow_unsigned: tuple[str, ...]  #: message names accepted unsigned
    reserve: float  #: s of timestamps reserved on disk ahead of use
    report_interval: float  #: s between reports of refused packets

    @classmethod
    def from_config(cls, section: Section, link_names: tuple[str, ...]) -> "SigningSettings":
        allowed = section.to_dict().get("allow_unsigned", [])
        if not isinstance(allowed, list) or not all(isinstance(n, str) for n in allowed):
            raise section.error("allow_unsigned", f"must be a list of message names, got {allowed!r}")
        names = {m.msgname for m in mavlink.mavlink_map.values()}
        for name in allowed:
            if name not in names:
                raise section.error("allow_unsigned", f"{name!r} is not a MAVLink message")
        return cls(
            key_file=section.string("key_file"),
            timestamp_file=section.string("timestamp_file"),
            links=tuple(section.strings("links", choices=link_names)),
            allow_unsigned=tuple(allowed),
            reserve=section.number("reserve", gt=0.0, le=3600.0),
            report_interval=section.number("report_interval", gt=0.0),
        )

    def with_key(self, key_file: str | None) -> "SigningSettings":
        """These settings with the key file given on the command line, if any."""
        return dataclasses.replace(self, key_file=key_file) if key_file else self


class Signing:
    """A program's signing: one key, one timestamp store, a :class:`LinkSigning`
    per signed link (each its own link id, as the spec asks)."""

    def __init__(self, key: bytes, store: TimestampStore, allow_unsigned=DEFAULT_ALLOW_UNSIGNED,
                 report_interval: float = DEFAULT_REPORT_INTERVAL, links: tuple[str, ...] = (),
                 first_link_id: int = 0):
        self.key = key
        self.store = store
        ids = {m.msgname: i for i, m in mavlink.mavlink_map.items()}
        self.allow_unsigned = frozenset(ids[name] for name in allow_unsigned)
        self.report_interval = report_interval
        self.signed_links = links
        self.links: list[LinkSigning] = []
        self.first_link_id = first_link_id
        self.streams: dict = {}  # every link's peers' stream timestamps (see LinkSigning)
        # the newest timestamp the previous run is known to have used (not
        # its reservation: a genuine peer's new stream starts near the clock,
        # which may be behind the reservation)
        self.floor = store.used()
        self.first_timestamp = store.start()
        self._next_report = 0.0
        self._warned: str | None = None

    @classmethod
    def from_settings(cls, settings: SigningSettings, program: str, base: Path | None = None,
                      first_link_id: int = 0) -> "Signing | None":
        """None when no key file is configured (signing off).  ``program``
        names the default timestamp file: each program keeps its own, as
        programs sharing one key file must not overwrite each other's."""
        if not settings.key_file:
            return None
        key_path = Path(settings.key_file).expanduser()
        if not key_path.is_absolute() and base is not None and not key_path.exists():
            key_path = base / key_path
        key = load_key(key_path)
        stamp = Path(settings.timestamp_file).expanduser() if settings.timestamp_file else \
            key_path.with_name(f"{key_path.name}.{program}.timestamp")
        if stamp.exists() and stamp.resolve() == key_path.resolve():
            raise ConfigError(f"signing timestamp {stamp}: that is the key file")
        store = TimestampStore(stamp, int(settings.reserve * TICKS_PER_SECOND))
        return cls(key, store, settings.allow_unsigned, settings.report_interval, settings.links, first_link_id)

    @classmethod
    def from_key_file(cls, key_file: str | Path, program: str, timestamp_file: str | Path | None = None,
                      links: tuple[str, ...] = (), first_link_id: int = 0) -> "Signing":
        """With the default settings (a program without a [signing] table)."""
        settings = SigningSettings(str(key_file), str(timestamp_file or ""), links, DEFAULT_ALLOW_UNSIGNED,
                                   DEFAULT_RESERVE, DEFAULT_REPORT_INTERVAL)
        return cls.from_settings(settings, program, first_link_id=first_link_id)

    def __repr__(self) -> str:  # never the key
        return f"Signing(key {key_fingerprint(self.key)}, {len(self.links)} links, timestamps in {self.store.path})"

    @property
    def fingerprint(self) -> str:
        return key_fingerprint(self.key)

    def signs(self, link_kind: str) -> bool:
        return link_kind in self.signed_links

    def link(self, name: str, purpose: str = GCS_LINK) -> LinkSigning:
        """The signing of a new link (link ids first_link_id, +1, +2... in
        creation order).  ``purpose`` picks the key: the key itself on
        ground-station links (what MAVProxy and other stations hold), a key
        derived from it for the simulator link (:func:`link_key`)."""
        if len(self.links) > 255:
            raise ValueError("MAVLink signing has 256 link ids")
        link = LinkSigning(name, link_key(self.key, purpose), (self.first_link_id + len(self.links)) % 256,
                           self.first_timestamp, self.allow_unsigned, self.streams, self.floor)
        self.links.append(link)
        return link

    def latest(self) -> int:
        """The newest timestamp any link has used or accepted."""
        return max([self.first_timestamp] + [link.state.timestamp for link in self.links])

    def close(self) -> None:
        """A clean exit: store the last timestamp used (TimestampStore.finish)."""
        self.store.finish(self.latest())

    def tick(self, now: float | None = None) -> None:
        """Keep timestamps on the clock and the disk reservation ahead of them.
        Cheap: call it every loop."""
        stamp = wall_timestamp(now)
        for link in self.links:
            link.refresh(stamp)
        self.store.advance(self.latest())

    def store_warning(self) -> str | None:
        """The timestamp store's write error, once per distinct error."""
        error = self.store.error
        if error is None or error == self._warned:
            return None
        self._warned = error
        return error

    def report(self, now: float) -> list[tuple[LinkSigning, dict[str, int], list[str]]]:
        """For each link that refused packets since the last report (at most one
        report per ``report_interval`` wall seconds): the link, its totals by
        reason and the message kinds refused."""
        if now < self._next_report:
            return []
        out = []
        for link in self.links:
            total = link.total_rejected
            if total != link.reported:
                link.reported = total
                kinds = sorted({name for _, name in link.rejected})
                out.append((link, link.counts(), kinds))
        if out:
            self._next_report = now + self.report_interval
        return out

    def totals(self) -> dict[str, int]:
        out = dict.fromkeys(REASONS, 0)
        for link in self.links:
            for reason, count in link.counts().items():
                out[reason] += count
        return out


def describe(counts: dict[str, int]) -> str:
    """'3 unsigned, 1 bad signature, 0 replayed, 0 future' (for logs)."""
    return ", ".join(f"{counts[k]} {k}" for k in REASONS)


def describe_short(counts: dict[str, int]) -> str:
    """The same within a STATUSTEXT's 50 characters (for counts below 1000):
    'sign refused: 3 unsig 1 badsig 2 replay 0 future'."""
    return (f"sign refused: {counts[UNSIGNED]} unsig {counts[BAD_SIGNATURE]} badsig "
            f"{counts[REPLAYED]} replay {counts[FUTURE]} future")
