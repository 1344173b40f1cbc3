"""Frames/s through the GStreamer element against the same pipeline without it and against cameraundistort.

For 720x576 and 1920x1080 BGR, ``videotestsrc ! <filter> ! fakesink
sync=false`` with, as the filter:

- ``none``: nothing (the pipeline's own cost: the test source and the sink);
- ``zoomcorr``: the element with a calibration, ``focal-mm`` set anew on every
  buffer from a pad probe (a zoom sweeping 3-50 mm), as a gimbal's telemetry
  would;
- ``cameraundistort``: GStreamer's OpenCV element (gst-plugins-bad, Debian's
  gstreamer1.0-opencv) with one fixed OpenCV calibration (the calibration's
  model at 8 mm exported as K and D); it cannot follow a zoom. Skipped where
  the element is absent; refused if its output equals its input (settings
  not taken).

The rate is measured at the sink between buffer 20 and the last, so the
start-up (the Python plugin loader, the OpenCL build) is left out; runs
are interleaved, medians reported. The timing runs in the system Python
(GStreamer's bindings), with this package on PYTHONPATH, as the element does.

Run: ``zoomcorr bench --gst [--quick]``; writes ``perf/results/gst.json`` and
``gst.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from .common import add_output, save_figure, write_json

SYSTEM_PYTHON = "/usr/bin/python3"
SIZES = {"720x576": (720, 576), "1920x1080": (1920, 1080)}


def _opencv_settings(lens, w, h):
    """cameraundistort's ``settings``: OpenCV's cameraMatrix and distCoeffs, serialized as it reads them."""
    import cv2
    import numpy as np
    from zoomcorr.host.calibration import Calibration

    cal = Calibration.load(lens)
    with tempfile.TemporaryDirectory() as tmp:
        yaml = Path(tmp) / "cam.yaml"
        cal.export_opencv(yaml, 8.0)
        fs = cv2.FileStorage(str(yaml), cv2.FILE_STORAGE_READ)
        K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
        fs.release()
    s = w / cal.frame_size[0]
    K = K.copy()
    K[:2] *= s
    out = cv2.FileStorage(".xml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    out.write("cameraMatrix", K)
    out.write("distCoeffs", np.asarray(D, np.float64))
    return out.releaseAndGetString()


def _run(kind, w, h, n, lens, env):
    settings = Path(lens).with_name(f"settings_{w}x{h}.xml")
    if kind == "cameraundistort" and not settings.exists():
        settings.write_text(_opencv_settings(lens, w, h))
    # the pipeline runs in the system Python, from a script that loads GStreamer before anything
    # else: with OpenCV's wheel loaded first, a pipeline holding the Python element crashed here
    r = subprocess.run([SYSTEM_PYTHON, str(Path(__file__).with_name("gst_child.py")), kind, str(w), str(h),
                        str(n), str(lens), str(settings)], capture_output=True, text=True, env=env, timeout=900,
                       check=False)
    if r.returncode != 0:
        raise RuntimeError(f"{kind} {w}x{h}: {(r.stderr.strip().splitlines() or ['failed'])[-1]}")
    return r.stdout.strip().splitlines()[-1]


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cases = list(results)
    kinds = ["none", "zoomcorr", "cameraundistort"]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, k in enumerate(kinds):
        ax.bar(np.arange(len(cases)) + i * 0.27, [results[c].get(k, {"fps": 0})["fps"] for c in cases], 0.27,
               label=k)
    ax.set_xticks(np.arange(len(cases)) + 0.27)
    ax.set_xticklabels([f"{c} BGR" for c in cases])
    ax.set_ylabel("frames / s (median)")
    ax.set_title("videotestsrc ! filter ! fakesink", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="zoomcorr bench --gst", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="720x576 only, one round, few frames")
    ap.add_argument("--rounds", type=int, default=None, help="runs of each pipeline (default 3; quick 1)")
    add_output(ap, "gst.json")
    args = ap.parse_args(argv)
    from ..gst import PLUGIN_PATH
    from ..host.calibration import Calibration

    # PYTHONSAFEPATH: the installed package, not a checkout's folders in the current directory
    env = dict(os.environ, GST_PLUGIN_PATH=str(PLUGIN_PATH), PYTHONPATH=sysconfig.get_paths()["purelib"],
               PYTHONSAFEPATH="1")
    rounds = args.rounds or (1 if args.quick else 3)
    sizes = ["720x576"] if args.quick else list(SIZES)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        env["GST_REGISTRY"] = str(Path(tmp) / "registry.bin")
        lens = Path(tmp) / "lens.json"
        Calibration.paper_camera().save(lens)
        kinds = ["none", "zoomcorr"]
        if subprocess.run(["gst-inspect-1.0", "cameraundistort"], capture_output=True, env=env,
                          check=False).returncode == 0:
            if _run("cameraundistort", 720, 576, 1, lens, env) == "active":
                kinds.append("cameraundistort")
            else:
                print("cameraundistort did not take the settings (output = input); left out", file=sys.stderr)
        for size in sizes:
            w, h = SIZES[size]
            n = 60 if args.quick else (300 if w < 1000 else 150)
            times = {k: [] for k in kinds}
            for r in range(rounds):
                for k in kinds[r % len(kinds):] + kinds[:r % len(kinds)]:
                    times[k].append(float(_run(k, w, h, n, lens, env)))
            results[size] = {k: {"fps": statistics.median(v), "ms": 1e3 / statistics.median(v), "runs": v}
                             for k, v in times.items()}
            print(size, {k: round(v["fps"], 1) for k, v in results[size].items()}, flush=True)
    data = {"results": results, "command": "zoomcorr bench --gst" + (" --quick" if args.quick else ""),
            "cpus": os.cpu_count()}
    out = write_json(args.output, data)
    plot(results, Path(args.output).with_suffix(".png"))
    print(json.dumps(results, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
