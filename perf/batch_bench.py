"""Batch throughput on Ray with 1 and 2 workers, and the stage costs a throughput model for N nodes needs.

On ``--videos`` H.264 + AAC clips (a zoom and pan over the real aerial
photo, a focal log each), ``correct_many`` runs with 1 worker and with 2,
each worker pinned to 1 thread (decoder, encoder and OpenCL), so that the two
runs use 1 and 2 cores alike. The rate is frames / the time from all workers
up to the last output (Ray's own start-up, about 3 s here, left out and
recorded apart).

Stage costs: in a process pinned to 1 thread (``POCL_MAX_PTHREAD_COUNT=1``),
the median time per frame to decode, to correct (the zoom changing every
frame) and to encode, and the bytes read and written per frame. They feed
the model in README (frames/s on N nodes of C cores each).

Run: ``zoomcorr bench --batch [--quick]``; writes ``perf/results/batch.json``
and ``batch.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from .common import add_output, save_figure, write_json

_STAGES = r"""
import json, statistics, sys, time
import numpy as np
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.stream.runner import Frame
from zoomcorr.host.stream.stage import FrameCorrection
from zoomcorr.host.focal import read_focal_log
from zoomcorr.host.stream.av import VideoSink, VideoSource
clip, lens, log, out = sys.argv[1:5]
src = VideoSource(clip, threads=1)
src.pix_fmt = src.native
t, frames = time.perf_counter(), [f for f in src if isinstance(f, Frame)]
decode = (time.perf_counter() - t) / len(frames)
stage = FrameCorrection(Calibration.load(lens), read_focal_log(log), (src.width, src.height), pix_fmt=src.pix_fmt)
stage(frames[0])
t = time.perf_counter()
images = [stage(f) for f in frames]
correct = (time.perf_counter() - t) / len(frames)
sink = VideoSink(out, src, (src.width, src.height), src.pix_fmt, codec="libx264", preset="fast", crf=18, threads=1)
t = time.perf_counter()
for f, im in zip(frames, images):
    sink.write(f, im)
sink.close()
encode = (time.perf_counter() - t) / len(frames)
src.close()
import os
print(json.dumps({"decode_ms": decode * 1e3, "correct_ms": correct * 1e3, "encode_ms": encode * 1e3,
                  "bytes_in_per_frame": os.path.getsize(clip) / len(frames),
                  "bytes_out_per_frame": os.path.getsize(out) / len(frames)}))
"""


def stage_costs(clip, lens, log, folder):
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT="1", OMP_NUM_THREADS="1", PYTHONSAFEPATH="1")
    r = subprocess.run([sys.executable, "-c", _STAGES, str(clip), str(lens), str(log), str(folder / "stages.mp4")],
                       capture_output=True, text=True, env=env, timeout=1200, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"stage costs: {(r.stderr.strip().splitlines() or ['failed'])[-1]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def plot(data, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = data["runs"]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.bar([f"{r['workers']} worker(s) x 1 thread" for r in runs], [r["frames_per_s"] for r in runs], color="C0")
    ax.set_ylabel("frames / s (whole batch)")
    ax.set_title(f"{data['videos']} clips {data['size']}, H.264 + AAC, on Ray", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    from ..batch import correct_many
    from .video_bench import make_clip

    ap = argparse.ArgumentParser(prog="zoomcorr bench --batch", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small clips")
    ap.add_argument("--videos", type=int, default=None, help="clips (default 6; quick 2)")
    ap.add_argument("--frames", type=int, default=None, help="frames per clip (default 150; quick 20)")
    ap.add_argument("--size", default=None, help="WxH (default 720x576; quick 320x256)")
    add_output(ap, "batch.json")
    args = ap.parse_args(argv)
    n_videos = args.videos or (2 if args.quick else 6)
    n = args.frames or (20 if args.quick else 150)
    w, h = (int(v) for v in (args.size or ("320x256" if args.quick else "720x576")).split("x"))
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clips = []
        for i in range(n_videos):
            sub = folder / f"in{i}"
            sub.mkdir()
            clip, lens, log = make_clip(sub, w, h, n)
            named = sub / f"flight{i}.mp4"
            clip.rename(named)
            log.rename(named.with_suffix(".csv"))
            clips.append(named)
        costs = stage_costs(clips[0], lens, clips[0].with_suffix(".csv"), folder)
        print("stage costs (1 thread):", {k: round(v, 2) for k, v in costs.items()}, flush=True)
        for workers in (1, 2):
            with open(os.devnull, "w") as quiet:
                s = correct_many(clips, folder / f"out{workers}", calib=lens, workers=workers, threads=1,
                                 segment_s=None, progress=False, log=quiet, options={"preset": "fast", "crf": 18})
            runs.append({"workers": workers, "threads": 1, "frames": s["frames"], "run_seconds": s["run_seconds"],
                         "startup_seconds": s["seconds"] - s["run_seconds"],
                         "frames_per_s": s["frames"] / s["run_seconds"]})
            print(f"{workers} worker(s): {runs[-1]['frames_per_s']:.1f} frames/s "
                  f"({s['frames']} frames in {s['run_seconds']:.1f} s, start-up {runs[-1]['startup_seconds']:.1f} s)",
                  flush=True)
    per_frame = costs["decode_ms"] + costs["correct_ms"] + costs["encode_ms"]
    data = {"videos": n_videos, "frames_per_video": n, "size": f"{w}x{h}", "encoder": "libx264 fast crf 18",
            "runs": runs, "speedup_2_vs_1": runs[1]["frames_per_s"] / runs[0]["frames_per_s"],
            "stage_costs_1_thread": costs, "model_frames_per_s_per_core": 1e3 / per_frame,
            "cpus": os.cpu_count(), "command": "zoomcorr bench --batch" + (" --quick" if args.quick else "")}
    out = write_json(args.output, data)
    plot(data, Path(args.output).with_suffix(".png"))
    print(json.dumps({k: v for k, v in data.items() if k != "runs"}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
