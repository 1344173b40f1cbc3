"""The flight check of an archive on Ray: 1 and 2 workers of 1 thread against one process.

``--videos`` flights (120 frames at 720x576 each, the paper's camera over the
scene of straight segments, each panning its own way: ``perf/flight.py``) are
written as H.264 with a focal log each, then checked against the right
calibration three ways: one after the other in this process with 1 thread
(``check_video``), and on a local Ray with 1 and with 2 workers of 1 thread
(``check_many``, as ``zoomcorr check VIDEO... --workers N``). The rate is the
frames sampled over the wall time of the call (Ray's own start-up, done
once before, is recorded apart; the workers' start is in the time).

Run: ``python -m zoomcorr.perf.check_ray_bench [--videos N]``; writes
``perf/results/check_ray.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from .common import add_output, environment, write_json

FRAMES = 120
SIZE = (720, 576)


def write_flights(folder, n):
    """``n`` flights of the paper's camera (videos and focal logs) and its calibration, in ``folder``."""
    from ..host.calibration import Calibration
    from .clips import write_video
    from .flight import line_scene, render_flight, sweep

    true = Calibration.paper_camera()
    view = true.frames(SIZE)
    focals = sweep(4.1, 50, FRAMES)
    models = [view(true.at(f)) for f in focals]
    scene = line_scene()
    videos = []
    for i in range(n):
        video = folder / f"flight{i}.mp4"
        write_video(video, render_flight(scene, models, focals, SIZE, seed=i), fps=24)
        video.with_suffix(".csv").write_text("frame,focal_mm\n" + "".join(f"{j},{float(f)!r}\n"
                                                                          for j, f in enumerate(focals)))
        videos.append(video)
    true.save(folder / "lens.json")
    return videos, true


def main(argv=None):
    from ..batch import _start_ray, check_many
    from ..calib.check import check_video
    from ..host.focal import focal_source

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--videos", type=int, default=4, help="flights (default 4)")
    add_output(ap, "check_ray.json")
    args = ap.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        videos, cal = write_flights(Path(tmp), args.videos)
        focals = [{"focal_log": str(v.with_suffix(".csv"))} for v in videos]
        t0 = time.perf_counter()
        sampled = 0
        for v, f in zip(videos, focals):
            sampled += check_video(v, cal, focal_source(**f), workers=1, progress=False).sampled
        runs.append({"how": "one process, 1 thread", "frames": sampled, "seconds": time.perf_counter() - t0})
        t0 = time.perf_counter()
        _start_ray(None, os.cpu_count(), tempfile.gettempdir())
        ray_start = time.perf_counter() - t0
        for workers in (1, 2):
            t0 = time.perf_counter()
            with open(os.devnull, "w") as quiet:
                checks, failed = check_many(videos, cal, focals, workers=workers, threads=1, progress=False,
                                            log=quiet)
            if failed:
                raise SystemExit(f"flights not checked: {failed}")
            runs.append({"how": f"Ray, {workers} worker(s) x 1 thread", "frames": sum(c.sampled for c in checks),
                         "seconds": time.perf_counter() - t0})
    for r in runs:
        r["frames_per_s"] = r["frames"] / r["seconds"]
        print(f"{r['how']}: {r['frames_per_s']:.1f} frames/s ({r['frames']} frames in {r['seconds']:.1f} s)",
              flush=True)
    data = {"videos": args.videos, "frames_per_video": FRAMES, "size": list(SIZE), "runs": runs,
            "ray_start_seconds": ray_start, "speedup_2_vs_1_worker": runs[2]["frames_per_s"] / runs[1]["frames_per_s"],
            "environment": environment(),
            "command": "python -m zoomcorr.perf.check_ray_bench"
            + (f" --videos {args.videos}" if args.videos != 4 else "")}
    out = write_json(args.output, data)
    print(json.dumps({k: v for k, v in data.items() if k not in ("runs", "environment")}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
