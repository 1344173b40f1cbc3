"""A STANAG 4609-style TS through tsdemux -> zoomcorr (klv pad) -> appsink, against the API (system Python).

Usage: gst_klv_frames.py CLIP.ts LENS.json. Decodes the clip twice with GStreamer:
once through the element with its klv pad linked to the demuxer's KLV, once without
it (the input pixels). The reference is the Corrector on those pixels with the model
at the field of view zoomcorr's own KLV reader gives for each frame's time. Prints
one JSON line: frames, the largest and mean absolute difference, the fields of view.
"""

import json
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstApp", "1.0")
from gi.repository import Gst

# isort: split
import numpy as np
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.klv import read_klv

from zoomcorr import Corrector

DECODE = "filesrc location={clip} ! tsdemux name=d d. ! queue ! h264parse ! avdec_h264 ! videoconvert " \
         "! video/x-raw,format=BGR"


def frames(description):
    pipe = Gst.parse_launch(description)
    sink = pipe.get_by_name("sink")
    pipe.set_state(Gst.State.PLAYING)
    out = []
    while True:
        sample = sink.emit("pull-sample")
        if sample is None:
            break
        caps = sample.get_caps().get_structure(0)
        w, h = caps.get_value("width"), caps.get_value("height")
        buf = sample.get_buffer()
        _ok, m = buf.map(Gst.MapFlags.READ)
        stride = len(m.data) // h
        img = np.frombuffer(m.data, np.uint8).reshape(h, stride)[:, :w * 3].reshape(h, w, 3).copy()
        buf.unmap(m)
        out.append((buf.pts, img))
    msg = pipe.get_bus().pop_filtered(Gst.MessageType.ERROR)
    pipe.set_state(Gst.State.NULL)
    if msg is not None:
        raise SystemExit(f"pipeline error: {msg.parse_error()[0].message}")
    return out


def main(clip, lens):
    Gst.init(None)
    got = frames(f"{DECODE.format(clip=clip)} ! zoomcorr name=z calib={lens} ! appsink name=sink sync=false "
                 "d. ! queue ! z.klv")
    raw = frames(f"{DECODE.format(clip=clip)} ! appsink name=sink sync=false")
    cal = Calibration.load(lens)
    log = read_klv(clip)
    h, w = raw[0][1].shape[:2]
    corr = Corrector(raw[0][1].shape, np.uint8)
    t0 = raw[0][0]
    diffs, fovs = [], []
    for i, ((pts, img), (pts_out, out)) in enumerate(zip(raw, got)):
        hfov = log.at(i, (pts - t0) / Gst.SECOND)
        fovs.append(round(hfov, 4))
        want = corr(img, cal.model_at(hfov, (w, h), key="hfov_deg")[0])
        d = np.abs(want.astype(int) - out.astype(int))
        diffs.append((int(d.max()), float(d.mean()), pts == pts_out))
    print(json.dumps({"frames": [len(raw), len(got)], "max": max(d[0] for d in diffs),
                      "mean": max(d[1] for d in diffs), "pts_kept": all(d[2] for d in diffs), "hfov": fovs}))


if __name__ == "__main__":
    main(*sys.argv[1:])
