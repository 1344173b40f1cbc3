"""MISB ST 0601 (UAS Datalink Local Set) KLV: the sensor's field of view per packet, as a focal source.

Full-motion video from aerial gimbals (STANAG 4609) carries the camera's
telemetry in a KLV data stream of the MPEG-TS: each packet is a 16-byte
universal key, a BER length and a local set of (tag, BER length, value)
items ending with a 16-bit checksum (tag 1). zoomcorr reads three tags:

=====  ==========================  ===========================================
tag    item                        encoding
=====  ==========================  ===========================================
2      precision time stamp        uint64, microseconds since 1970 (UTC)
16     sensor horizontal FOV       uint16 mapped onto 0-180 degrees
17     sensor vertical FOV         uint16 mapped onto 0-180 degrees
=====  ==========================  ===========================================

The 16-bit tags quantise the field of view to 180/65535 degrees (about
0.0027 degrees, a few parts in 10^4 of a telephoto field of view).

A packet is matched to the video by its presentation time stamp (PTS) in
the transport stream; a stream whose packets carry none (asynchronous KLV)
is matched by the packets' tag 2 time stamps, the first packet taken at the
first video frame. :func:`read_klv` gives a
:class:`~zoomcorr.host.focal.FocalLog` of fields of view by time; packets
that fail (bad key, truncated, checksum, no tag 16, a field of view of 0)
are left out and reported in one warning line with their span, or refused
with ``strict``.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from .errors import InputError
from .focal import FocalLog
from .zoomkey import from_law, to_law

#: The UAS Datalink Local Set's 16-byte universal key (ST 0601).
UAS_LS_KEY = bytes.fromhex("060E2B34020B01010E01030101000000")
TAG_CHECKSUM, TAG_TIME, TAG_HFOV, TAG_VFOV = 1, 2, 16, 17
FOV_SCALE = 180.0 / 65535.0


class KlvError(ValueError):
    """One packet that cannot be used; the message says why."""


def ber_length(buf, i):
    """(length, index after it) of the BER length at ``buf[i]``: short form < 128, else 0x80 | byte count."""
    if i >= len(buf):
        raise KlvError("truncated before a length")
    b = buf[i]
    if b < 0x80:
        return b, i + 1
    n = b & 0x7F
    if n == 0 or n > 8 or i + 1 + n > len(buf):
        raise KlvError(f"bad BER length (0x{b:02x})")
    return int.from_bytes(buf[i + 1:i + 1 + n], "big"), i + 1 + n


def ber_oid(buf, i):
    """(tag, index after it) of a BER-OID tag: 7 bits per byte, the high bit saying more follow."""
    tag = 0
    for _ in range(4):
        if i >= len(buf):
            raise KlvError("truncated inside a tag")
        b = buf[i]
        tag = (tag << 7) | (b & 0x7F)
        i += 1
        if b < 0x80:
            return tag, i
    raise KlvError("tag longer than 4 bytes")


def checksum(data):
    """ST 0601's 16-bit checksum: bytes summed as big-endian 16-bit words (the first byte high)."""
    even = sum(data[0::2])
    odd = sum(data[1::2])
    return ((even << 8) + odd) & 0xFFFF


def split_packets(buf):
    """The UAS Datalink LS packets in ``buf`` (a PES payload may hold several, back to back).

    Returns ``(packets, problems)``: the packets' bytes, and a reason for
    each stretch of bytes that is not one.
    """
    buf = bytes(buf)
    out, problems, i = [], [], 0
    while i < len(buf):
        if buf[i:i + 16] != UAS_LS_KEY:
            j = buf.find(UAS_LS_KEY, i + 1)
            problems.append("not a UAS Datalink Local Set (unknown key)" if i == 0 or j < 0 else
                            "bytes between packets")
            if j < 0:
                break
            i = j
            continue
        try:
            n, start = ber_length(buf, i + 16)
        except KlvError as exc:
            problems.append(str(exc))
            break
        if start + n > len(buf):
            problems.append(f"truncated: {len(buf) - start} of {n} bytes")
            break
        out.append(buf[i:start + n])
        i = start + n
    return out, problems


def decode(packet):
    """The items of one UAS Datalink LS packet: ``{tag: raw bytes}``, the checksum verified.

    Raises :class:`KlvError` for a bad key, a bad length, a truncated item or
    a checksum that does not match.
    """
    packet = bytes(packet)
    if packet[:16] != UAS_LS_KEY:
        raise KlvError("not a UAS Datalink Local Set (unknown key)")
    n, i = ber_length(packet, 16)
    end = i + n
    if end > len(packet):
        raise KlvError(f"truncated: {len(packet) - i} of {n} bytes")
    items = {}
    while i < end:
        tag, i = ber_oid(packet, i)
        size, i = ber_length(packet, i)
        if i + size > end:
            raise KlvError(f"item {tag} runs past the packet")
        if tag == TAG_CHECKSUM:
            if size != 2 or i + 2 != end:
                raise KlvError("the checksum (tag 1) must be the last item, 2 bytes")
            want = int.from_bytes(packet[i:i + 2], "big")
            got = checksum(packet[:i])
            if got != want:
                raise KlvError(f"checksum 0x{want:04x} does not match the packet's 0x{got:04x}")
        items.setdefault(tag, packet[i:i + size])
        i += size
    if TAG_CHECKSUM not in items:
        raise KlvError("no checksum (tag 1)")
    return items


def fov_deg(raw):
    """A field of view (tags 16 and 17) in degrees from its two bytes."""
    if len(raw) != 2:
        raise KlvError(f"field of view must be 2 bytes, got {len(raw)}")
    return struct.unpack(">H", raw)[0] * FOV_SCALE


def time_us(raw):
    """The precision time stamp (tag 2): microseconds since 1970."""
    if len(raw) != 8:
        raise KlvError(f"precision time stamp must be 8 bytes, got {len(raw)}")
    return struct.unpack(">Q", raw)[0]


def reading(packet):
    """``(hfov_deg, vfov_deg or None, time_us or None)`` of one packet; :class:`KlvError` if unusable."""
    items = decode(packet)
    if TAG_HFOV not in items:
        raise KlvError("no sensor horizontal field of view (tag 16)")
    h = fov_deg(items[TAG_HFOV])
    if not 0 < h < 180:
        raise KlvError(f"horizontal field of view {h:.4f} deg is outside 0-180 deg")
    v = fov_deg(items[TAG_VFOV]) if TAG_VFOV in items else None
    t = time_us(items[TAG_TIME]) if TAG_TIME in items else None
    return h, v, t


def encode(items):
    """One UAS Datalink LS packet of ``items`` (``{tag: raw bytes}``, tags < 128) with its checksum.

    For tests and for users who write KLV (e.g. to tag a simulated flight).
    """
    body = b"".join(bytes([t]) + _ber(len(v)) + bytes(v) for t, v in items.items() if t != TAG_CHECKSUM)
    head = UAS_LS_KEY + _ber(len(body) + 4)
    partial = head + body + bytes([TAG_CHECKSUM, 2])
    return partial + checksum(partial).to_bytes(2, "big")


def fov_bytes(deg):
    return struct.pack(">H", int(round(float(deg) / FOV_SCALE)))


def _ber(n):
    if n < 0x80:
        return bytes([n])
    b = n.to_bytes((n.bit_length() + 7) // 8, "big")
    return bytes([0x80 | len(b)]) + b


def left_out(name, problems, holes):
    """One line about the packets left out (count, span, first reasons) and the gaps between packets, or None."""
    parts = []
    if problems:
        times = [t for t, _ in problems if t is not None]
        span = f" between {min(times):.3f} and {max(times):.3f} s" if times else ""
        reasons = sorted({r for _, r in problems})
        parts.append(f"{len(problems)} KLV packet(s) of {name}{span} were left out ({'; '.join(reasons[:3])}"
                     f"{'; ...' if len(reasons) > 3 else ''})")
    if holes:
        a, b = max(holes, key=lambda g: g[1] - g[0])
        parts.append(f"{name} has {len(holes)} gap(s) without packets, the longest {b - a:.2f} s ({a:.3f}-{b:.3f} s)")
    if not parts:
        return None
    return "; ".join(parts) + ": the frames there took the field of view interpolated between the packets around them"


def gaps(times):
    """(start, end) of the gaps between packets longer than 3 times the typical interval (and 0.25 s more)."""
    t = np.asarray(times, np.float64)
    if t.size < 3:
        return []
    d = np.diff(t)
    typical = float(np.median(d))
    return [(float(t[i]), float(t[i + 1])) for i in np.flatnonzero(d > max(3 * typical, typical + 0.25))]


class Timeline:
    """Fields of view arriving live (the GStreamer element's klv pad), looked up by presentation time.

    Entries are added in stream order; :meth:`at` interpolates in the law's
    variable between the packets around a time, and holds the nearest one
    outside them. Only the last ``keep`` entries are kept (a live stream is endless).
    """

    def __init__(self, keep=4096):
        self.times, self.x, self.keep = [], [], keep

    def add(self, t, hfov):
        if self.times and t <= self.times[-1]:
            return False
        self.times.append(t)
        self.x.append(to_law("hfov_deg", hfov))
        if len(self.times) > self.keep:
            del self.times[:len(self.times) - self.keep], self.x[:len(self.x) - self.keep]
        return True

    def covers(self, t):
        """Whether a packet at or after ``t`` has arrived (so that ``at(t)`` interpolates)."""
        return bool(self.times) and self.times[-1] >= t

    def at(self, t):
        """The field of view (degrees) at time ``t``; None before any packet."""
        if not self.times:
            return None
        return from_law("hfov_deg", float(np.interp(t, self.times, self.x)))


def collect(packets, name="KLV", strict=False):
    """A :class:`~zoomcorr.host.focal.FocalLog` of fields of view from ``(time_s or None, payload bytes)`` pairs
    in stream order; the packets left out and the gaps are its notes (one warning line).

    ``time_s`` is the packet's time from the first video frame (its PTS);
    where no packet has one, tag 2 time stamps count from the first packet.
    Packets whose time does not increase are left out as repeats.
    """
    good, problems = [], []
    for t, payload in packets:
        parts, trouble = split_packets(payload)
        problems += [(t, r) for r in trouble]
        for p in parts:
            try:
                h, _, stamp = reading(p)
            except KlvError as exc:
                problems.append((t, str(exc)))
                continue
            good.append((t, stamp, h))
    if strict and problems:
        t, why = problems[0]
        at = f" at {t:.3f} s" if t is not None else ""
        raise InputError(f"{name}: a KLV packet{at} cannot be used ({why}) (strict: refused)")
    if not good:
        raise InputError(f"{name}: no usable ST 0601 packet with a field of view (tag 16)"
                         + (f"; {len(problems)} packet(s) failed: {problems[0][1]}" if problems else ""))
    if all(t is None for t, _, _ in good):
        if any(s is None for _, s, _ in good):
            raise InputError(f"{name}: the KLV packets carry neither PTS nor precision time stamps (tag 2), "
                             f"so they cannot be matched to frames")
        s0 = good[0][1]
        good = [((s - s0) / 1e6, s, h) for _, s, h in good]
    times, fovs = [], []
    for t, _, h in good:
        if t is None or not math.isfinite(t):
            problems.append((None, "no PTS"))
        elif times and t <= times[-1]:
            if t < times[-1]:
                problems.append((t, "time goes back"))
        else:
            times.append(t)
            fovs.append(h)
    holes = gaps(times)
    if strict and holes:
        a, b = holes[0]
        raise InputError(f"{name}: no KLV packet for {b - a:.2f} s ({a:.3f}-{b:.3f} s) (strict: refused)")
    # a packet holds until the next: the stream covers one typical interval past its last packet
    end = times[-1] + (float(np.median(np.diff(times))) if len(times) > 1 else 0.0)
    return FocalLog("time_s", times, fovs, name=name, end=end, strict=strict, zoom_key="hfov_deg",
                    notes=[left_out(name, problems, holes)])


def read_klv(path, strict=False):
    """The focal log (fields of view by time, :func:`collect`) of the first KLV data stream of the video ``path``.

    One pass over the file's packets, demuxed but not decoded. The packets'
    times count from the first video frame's, as the frames' do.
    """
    from .stream.av import _av, av_reason

    av = _av()
    try:
        c = av.open(str(path))
    except (av.error.FFmpegError, ValueError, OSError) as exc:
        raise InputError(f"{str(path)!r} could not be opened by FFmpeg: {av_reason(exc)}") from None
    with c:
        data = [s for s in c.streams if s.type == "data" and (getattr(s, "name", None) or "").lower() == "klv"]
        if not data:
            kinds = ", ".join(f"#{s.index} {s.type}" + (f" ({s.name})" if getattr(s, "name", None) else "")
                              for s in c.streams) or "none"
            raise InputError(f"{str(path)!r} has no KLV data stream (its streams: {kinds}); "
                             f"--focal-source klv needs MISB ST 0601 metadata in the video")
        if not c.streams.video:
            raise InputError(f"{str(path)!r} has no video stream")
        video, klv = c.streams.video[0], data[0]
        first, packets = None, []
        for p in c.demux(video, klv):
            if p.stream is video:
                if p.pts is not None and (first is None or p.pts < first):
                    first = p.pts
            elif p.size:
                packets.append((p.pts, bytes(p)))
        t0 = float(first * video.time_base) if first is not None else 0.0
        tb = klv.time_base
        timed = [(None if pts is None else float(pts * tb) - t0, payload) for pts, payload in packets]
    from pathlib import Path
    return collect(timed, name=f"KLV of {Path(str(path)).name}", strict=strict)
