"""Link hardening of the service: trusted source, packet authentication, link settings.

:class:`SourceGate` decides, before a datagram is decoded, whether it comes from the trusted
sender:

* **Source**: with ``source=(host, port)`` only datagrams from that address are taken; without,
  the first sender whose datagram decodes is pinned, and every other sender is dropped (counted
  ``untrusted_source``). A pinned sender that has been silent for ``repin_s`` (default 2 s:
  the stream is long stale by then) may be replaced by the next sender whose datagram decodes,
  e.g. a machine computer that restarted on a new port. A configured ``source`` is never
  replaced.
* **Authentication** (optional): with a key, each datagram must be a sensor packet followed by
  its 32-byte HMAC-SHA256 tag over the packet bytes (:func:`sign`); a missing or wrong tag is
  rejected with reason ``auth``. The sequence number inside the authenticated packet protects
  against replays of old packets (duplicates and late packets are dropped by the tracker).

:class:`LinkConfig` gathers the settings of the service's link handling (reordering window,
gap bridging, lag limits); see :class:`~loadtwin.realtime.service.Service`.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from pathlib import Path

from loadtwin.errors import LoadtwinError, PacketError

__all__ = ["TAG_SIZE", "LinkConfig", "SourceGate", "read_key", "sign"]

TAG_SIZE = 32
"""Size of the HMAC-SHA256 tag appended to an authenticated sensor packet [bytes]."""

MIN_KEY_BYTES = 16
"""Shortest key accepted from a key file [bytes]."""

MAX_KEY_BYTES = 4096
"""Longest key file accepted [bytes]."""


def sign(packet: bytes, key: bytes) -> bytes:
    """``packet`` followed by its HMAC-SHA256 tag under ``key`` (what an authenticated sender
    sends)."""
    return packet + hmac.new(key, packet, hashlib.sha256).digest()


def read_key(path: str | Path) -> bytes:
    """The key of a key file: its bytes with surrounding whitespace removed.

    Raises:
        LoadtwinError: Unreadable file, shorter than :data:`MIN_KEY_BYTES` or longer than
            :data:`MAX_KEY_BYTES`.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_KEY_BYTES:
            raise LoadtwinError(f"{p}: key file of {size} bytes, at most {MAX_KEY_BYTES}")
        key = p.read_bytes().strip()
    except OSError as e:
        raise LoadtwinError(f"{p}: cannot read the key file: {e.strerror or e}") from None
    if len(key) < MIN_KEY_BYTES:
        raise LoadtwinError(f"{p}: key of {len(key)} bytes, at least {MIN_KEY_BYTES} needed")
    return key


@dataclass(frozen=True)
class LinkConfig:
    """How the service handles an imperfect link.

    Attributes:
        reorder_window: Packets held while waiting for a missing one (0: no reordering).
        reorder_timeout: Longest a packet is held waiting for a missing one [s of receiver
            time].
        bridge_max: Longest run of missing samples bridged by interpolation (0: none); a
            longer gap is passed to the pipeline as a gap.
        bridge_mode: ``"interpolate"`` (linear between the neighbours) or ``"hold"`` (the
            last sample repeated, time interpolated).
        bridge_sigma_factor: A bridged result's sigma is the pipeline's times this factor.
        lag_s: Data older than this when processed is flagged ``LAGGING``, and the service
            sheds queued packets to catch up [s].
        max_age_s: Data older than this is never shown as ok: status ``unknown`` (``danger``
            stays ``danger``) and ``Fault.LAG`` [s].
        lag_hold_s: After shedding, results stay flagged ``LAGGING`` this long [s].
    """

    reorder_window: int = 3
    reorder_timeout: float = 0.005
    bridge_max: int = 20
    bridge_mode: str = "interpolate"
    bridge_sigma_factor: float = 2.0
    lag_s: float = 0.1
    max_age_s: float = 0.2
    lag_hold_s: float = 1.0

    def __post_init__(self) -> None:
        if self.reorder_window < 0 or self.bridge_max < 0:
            raise ValueError("reorder_window and bridge_max must be >= 0")
        if self.bridge_mode not in ("interpolate", "hold"):
            raise ValueError(
                f"bridge_mode must be 'interpolate' or 'hold', not {self.bridge_mode!r}"
            )
        if not (self.reorder_timeout >= 0 and 0 < self.lag_s <= self.max_age_s):
            raise ValueError("need reorder_timeout >= 0 and 0 < lag_s <= max_age_s")
        if not self.bridge_sigma_factor >= 1.0:
            raise ValueError("bridge_sigma_factor must be >= 1")


def _addr(a: object) -> tuple[str, int] | None:
    if isinstance(a, tuple) and len(a) >= 2:
        return (str(a[0]), int(a[1]))
    return None


class SourceGate:
    """Trusted-sender filter and HMAC check (module docstring).

    Args:
        source: The trusted sender ``(host, port)``; None: pin the first one.
        key: HMAC-SHA256 key; None: no authentication.
        repin_s: Silence of a pinned (not configured) sender after which another may take
            its place [s of receiver time].
        pin: Pin the first sender (default); False accepts every sender (the behaviour
            before this filter existed; for comparisons).

    Attributes:
        pinned: The trusted sender now, or None.
        untrusted: Datagrams dropped because of their source.
        repins: Times a silent pinned sender was replaced.
    """

    def __init__(
        self,
        source: tuple[str, int] | None = None,
        key: bytes | None = None,
        *,
        repin_s: float = 2.0,
        pin: bool = True,
    ) -> None:
        self.pin = pin
        self.configured = source is not None
        self.pinned: tuple[str, int] | None = _addr(source) if source is not None else None
        self.key = key
        self.repin_s = repin_s
        self.untrusted = 0
        self.repins = 0
        self._last_seen = -float("inf")

    def admit(
        self, data: bytes | bytearray | memoryview, source: object, now: float
    ) -> bytes | None:
        """The sensor packet bytes of a datagram, if it may be decoded.

        Returns:
            The packet (the tag removed when a key is set); None for an untrusted source
            (counted in :attr:`untrusted`).

        Raises:
            PacketError: ``auth``, a missing or wrong tag.
        """
        addr = _addr(source)
        foreign = self.pinned is not None and addr is not None and addr != self.pinned
        if foreign and (self.configured or now - self._last_seen <= self.repin_s):
            self.untrusted += 1
            return None
        raw = bytes(data)
        if self.key is not None:
            if len(raw) <= TAG_SIZE:
                raise PacketError("auth", f"{len(raw)} bytes, no room for the HMAC tag")
            pkt, tag = raw[:-TAG_SIZE], raw[-TAG_SIZE:]
            good = hmac.new(self.key, pkt, hashlib.sha256).digest()
            if not hmac.compare_digest(tag, good):
                raise PacketError("auth", "HMAC-SHA256 tag does not match")
            return pkt
        return raw

    def accepted(self, source: object, now: float) -> None:
        """Note that a datagram from ``source`` decoded (pins it if nothing is pinned)."""
        addr = _addr(source)
        if addr is None or not self.pin:
            return
        if self.pinned != addr:
            if self.pinned is not None:
                self.repins += 1
            self.pinned = addr
        self._last_seen = now
