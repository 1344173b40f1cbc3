"""Soak test: 10,000 frames of 720x576 with the focal length changing every frame.

Checks that resident memory at the end is within 5 % of what it was after the
first 100 frames, and that the corrector's OpenCL buffers do not grow. Not
part of ``make test`` (it takes about a minute). Run:
``python -m zoomcorr.perf.soak [--frames N]``; writes ``perf/results/soak.json``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np

from ..host.calibration import Calibration
from ..host.corrector import Corrector
from .common import add_output, environment, write_json


def rss_mib():
    """Current resident set size, MiB (from /proc; falls back to the peak)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * resource.getpagesize() / 2 ** 20
    except OSError:  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    add_output(ap, "soak.json")
    args = ap.parse_args(argv)
    cal = Calibration.paper_camera()
    w, h = cal.frame_size
    rng = np.random.default_rng(0)
    frames = [(rng.random((h, w, 3)) * 255).astype(np.uint8) for _ in range(4)]
    corr = Corrector((h, w, 3), np.uint8)
    out = np.empty((h, w, 3), np.uint8)
    lo, hi = cal.law.focal_range_mm
    samples = []
    t0 = time.perf_counter()
    rss_100 = None
    for i in range(args.frames):
        focal = lo + (hi - lo) * (0.5 + 0.5 * np.sin(i / 97.0))  # changes every frame
        corr(frames[i % 4], cal.at(focal), out=out)
        if i == 99:
            rss_100 = rss_mib()
            bufs_100 = (len(corr._buffers), sum(b.size for b in corr._buffers.values()))
        if i % 1000 == 999:
            samples.append({"frame": i + 1, "rss_mib": round(rss_mib(), 2),
                            "seconds": round(time.perf_counter() - t0, 2)})
            print(json.dumps(samples[-1]), flush=True)
    rss_end = rss_mib()
    bufs_end = (len(corr._buffers), sum(b.size for b in corr._buffers.values()))
    data = {"frames": args.frames, "rss_after_100_mib": round(rss_100, 2), "rss_end_mib": round(rss_end, 2),
            "rss_growth_fraction": round(rss_end / rss_100 - 1, 4),
            "buffers_after_100": bufs_100, "buffers_end": bufs_end,
            "frames_per_s": round(args.frames / (time.perf_counter() - t0), 1),
            "passed": bool(rss_end <= 1.05 * rss_100 and bufs_end == bufs_100),
            "samples": samples, "environment": environment(corr.queue),
            "command": "python -m zoomcorr.perf.soak"}
    write_json(args.output, data)
    print(json.dumps({k: v for k, v in data.items() if k not in ("samples", "environment")}))
    return 0 if data["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
