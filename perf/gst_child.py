"""One timed GStreamer pipeline for perf/gst_bench.py, run by the system Python as a script.

Usage: gst_child.py KIND W H N LENS.json SETTINGS.xml. GStreamer is loaded first,
before NumPy or anything that loads OpenCV's wheel (see gst_bench.py). Prints the
frames/s at the sink between buffer 20 and the last, or with N = 1 "active" or
"refused" (whether the filter changed the frame).
"""

import sys
import time

import gi

gi.require_version("Gst", "1.0")
from gi.repository import Gst


def main(kind, w, h, n, lens, settings):
    Gst.init(None)
    n = int(n)
    caps = f"video/x-raw,format=BGR,width={w},height={h},framerate=25/1"    # sync=false: as fast as it goes
    crop = "" if int(w) * 4 == int(h) * 5 else "crop=center "     # the 5:4 calibration on 16:9 frames
    middle = {"none": "", "zoomcorr": f"! zoomcorr name=f calib={lens} focal-mm=8 {crop}",
              "cameraundistort": "! cameraundistort name=f "}[kind]
    check = n == 1
    sink = "appsink name=sink sync=false" if check else "fakesink name=sink sync=false"
    pipe = Gst.parse_launch(f"videotestsrc num-buffers={n} pattern=smpte ! {caps} ! tee name=t ! queue "
                            f"{middle}! {sink}" + (" t. ! queue ! appsink name=raw sync=false" if check else ""))
    f = pipe.get_by_name("f")
    if kind == "cameraundistort":
        with open(settings) as fh:
            f.set_property("settings", fh.read())
    if kind == "zoomcorr":
        focals = [3 * (50 / 3) ** (i / 63) for i in range(64)]   # a zoom sweep, a new focal length per buffer
        count = [0]

        def zoom(pad, info):
            count[0] += 1
            f.set_property("focal-mm", focals[count[0] % len(focals)])
            return Gst.PadProbeReturn.OK
        f.get_static_pad("sink").add_probe(Gst.PadProbeType.BUFFER, zoom)
    stamps = []

    def stamp(pad, info):
        stamps.append(time.perf_counter())
        return Gst.PadProbeReturn.OK
    if not check:
        pipe.get_by_name("sink").get_static_pad("sink").add_probe(Gst.PadProbeType.BUFFER, stamp)
    pipe.set_state(Gst.State.PLAYING)
    if check:
        out = pipe.get_by_name("sink").emit("pull-sample").get_buffer()
        raw = pipe.get_by_name("raw").emit("pull-sample").get_buffer()
        same = out.extract_dup(0, out.get_size()) == raw.extract_dup(0, raw.get_size())
        pipe.set_state(Gst.State.NULL)
        print("refused" if same else "active")
        return
    msg = pipe.get_bus().timed_pop_filtered(600 * Gst.SECOND, Gst.MessageType.EOS | Gst.MessageType.ERROR)
    pipe.set_state(Gst.State.NULL)
    if msg is None or msg.type == Gst.MessageType.ERROR:
        raise SystemExit(msg.parse_error()[0].message if msg else f"{kind}: timed out")
    skip = 20
    print((len(stamps) - 1 - skip) / (stamps[-1] - stamps[skip]))


if __name__ == "__main__":
    main(*sys.argv[1:])
