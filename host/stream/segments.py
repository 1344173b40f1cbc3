"""Long videos in parts: split at keyframes, corrected apart, joined by stream copy (``zoomcorr batch``)."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..imageio import output_file
from .av import _av

def keyframe_segments(path, seconds):
    """Keyframe-aligned parts of about ``seconds`` each: ``[(start_pts, end_pts, index0, origin_pts)]``.

    Reads the video's packets without decoding. A part starts at the first
    keyframe at or after each multiple of ``seconds`` from the first frame;
    the last part's ``end_pts`` is None. ``index0`` is the number of frames
    shown before the part (frames are numbered as in the whole video).
    Returns one part when the video is shorter than two.
    """
    av = _av()
    with av.open(str(path)) as c:
        v = c.streams.video[0]
        tb = float(v.time_base)
        pts, keys = [], []
        for packet in c.demux(v):
            if packet.pts is None:
                continue
            pts.append(packet.pts)
            if packet.is_keyframe:
                keys.append(packet.pts)
    if not pts:
        raise InputError(f"video {str(path)!r} has no video packets with timestamps")
    pts.sort()
    origin = pts[0]
    bounds, k = [], 1
    for key in sorted(keys):
        if key > origin and (key - origin) * tb >= k * seconds:
            bounds.append(key)
            k = int((key - origin) * tb // seconds) + 1
    if bounds and (pts[-1] - bounds[-1]) * tb < seconds / 2:
        bounds.pop()                                      # no short tail part
    import bisect

    starts = [origin, *bounds]
    return [(lo, hi, bisect.bisect_left(pts, lo), origin)
            for lo, hi in zip(starts, [*bounds, None])]


def join_segments(parts, original, dst):
    """Join corrected parts (video only, in order) into ``dst``, copying ``original``'s other streams.

    Packets are copied, not re-encoded, and written interleaved by time, so
    memory does not grow with the length. Written atomically.
    """
    import heapq

    av = _av()
    with output_file(dst, original, suffixes=None) as tmp:
        inp = av.open(str(original))
        sources = [av.open(str(p)) for p in parts]
        out = av.open(str(tmp), "w")
        try:
            vs = out.add_stream_from_template(sources[0].streams.video[0])
            others = {}
            supported = out.supported_codecs
            for s in inp.streams:
                if s.type in ("audio", "data", "subtitle") and s is not inp.streams.video[0]:
                    name = s.codec_context.name if s.codec_context is not None else getattr(s, "name", "")
                    if name in supported or vs.codec_context.name not in supported:
                        others[s.index] = out.add_stream_from_template(s)
            out.metadata.update({k: v for k, v in inp.metadata.items()
                                 if k not in ("encoder", "major_brand", "minor_version", "compatible_brands")})

            def video():
                for src in sources:
                    for packet in src.demux(src.streams.video[0]):
                        if packet.dts is not None:
                            yield float(packet.dts * packet.time_base), 0, packet, vs

            def rest():
                wanted = [inp.streams[i] for i in others]
                for packet in (inp.demux(*wanted) if wanted else ()):
                    if packet.dts is not None:
                        yield float(packet.dts * packet.time_base), 1, packet, others[packet.stream_index]

            for _, _, packet, stream in heapq.merge(video(), rest(), key=lambda t: (t[0], t[1])):
                packet.stream = stream
                out.mux(packet)
        finally:
            out.close()
            inp.close()
            for src in sources:
                src.close()
    return Path(dst)
