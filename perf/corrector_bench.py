"""Throughput of the frame corrector against OpenCV, in one run, on the same frames.

For each size (720x576, 1920x1080, 3840x2160) and pixel format (gray, BGR
uint8), the median time per frame after warm-up of:

- ``zoomcorr``: the public API as a drop-in user calls it, NumPy frame in and
  NumPy frame out, the parameters changing on every frame;
- ``zoomcorr_k2``: the same with a second coefficient (k2 != 0, the radial
  table and its Newton step), the same sweep of k1;
- ``zoomcorr_nogather``: the same as ``zoomcorr`` with the tuned kernel's
  gathers off (its word reads lane by lane), so the record shows what they bring;
- ``zoomcorr_batch``: the same through ``correct_batch`` (8 frames a call);
- ``zoomcorr_device``: frames already on the device, result left there
  (no host<->device transfers);
- ``cv_remap_16sc2`` / ``cv_remap_32fc1``: ``cv2.remap`` with a map computed
  once (OpenCV's best case, which cannot follow a changing zoom);
- ``cv_initmap_remap``: ``cv2.initUndistortRectifyMap`` + ``cv2.remap`` per
  frame, and ``cv_undistort``: ``cv2.undistort`` per frame (what an OpenCV
  user must do when the zoom changes);
- ``ffmpeg_lenscorrection``: FFmpeg's own ``lenscorrection`` filter (bilinear),
  on the same frames in an FFmpeg process (see :func:`ffmpeg_lenscorrection`),
  what a user of FFmpeg's filters would otherwise choose;
- ``numpy_twin``: the NumPy reference (720x576 only, it is slow);
- ``memcpy``: a copy of the frame into the output (``np.copyto``), the floor
  any corrector that reads and writes the frame once is measured against.

The JSON's ``environment`` names the CPU, its vector ISA and the kernel
shape in use (tuned or the device's default).

All of a case's contenders are timed in interleaved rounds (each round calls
each once), so that a shared machine's drifts hit them alike; the ratios are
of medians from the same rounds. OpenCV runs with as many threads as there
are cores. Run:
``zoomcorr bench [--quick]``; writes ``perf/results/corrector.json`` and ``.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np

from ..host.corrector import Corrector
from ..host.model import DivisionModel
from ..host.reference import undistort_reference
from ..host.tuner import with_k2
from .common import (
    add_output,
    environment,
    interleaved_times,
    median_time,
    save_figure,
    write_json,
)

SIZES = {"720x576": (720, 576), "1920x1080": (1920, 1080), "3840x2160": (3840, 2160)}


def frames_for(w, h, channels, n=8, seed=0):
    """``n`` textured test frames (a real photo, tiled and shifted)."""
    import cv2

    from ..demo import sample_path
    from ..host.imageio import read_image

    photo = read_image(sample_path())
    rng = np.random.default_rng(seed)
    reps = (int(np.ceil(h / photo.shape[0])) + 1, int(np.ceil(w / photo.shape[1])) + 1, 1)
    big = np.tile(photo, reps)
    out = []
    for _ in range(n):
        y0, x0 = rng.integers(0, photo.shape[0]), rng.integers(0, photo.shape[1])
        f = np.ascontiguousarray(big[y0:y0 + h, x0:x0 + w])
        out.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if channels == 1 else f)
    return out


def zoom_models(w, h, n):
    """Parameters changing every frame: a zoom sweep from barrel to pincushion."""
    c = ((w - 1) / 2, (h - 1) / 2)
    kmax = DivisionModel(0, *c).k1_limit(w, h)
    return [DivisionModel(f * kmax, c[0] + 3 * np.sin(i), c[1] - 2 * np.cos(i))
            for i, f in enumerate(np.linspace(-0.5, 0.3, n))]


def zoom_models_k2(w, h, n):
    """The same sweep with a second coefficient, its sign alternating frame by frame (the tuner's rule)."""
    return with_k2(zoom_models(w, h, n), w, h)


def opencv_camera(model, w, h):
    """A Brown-model camera of similar strength, for OpenCV's per-frame map (cost, not accuracy)."""
    f = float(max(w, h))
    K = np.array([[f, 0, model.xc], [0, f, model.yc], [0, 0, 1]], np.float64)
    dist = np.array([model.k1 * f * f, 0, 0, 0, 0], np.float64)
    return K, dist


def bench_case(w, h, channels, repeats, with_twin, backends=()):
    import cv2
    import pyopencl.array as cla

    frames = frames_for(w, h, channels)
    models = zoom_models(w, h, 64)
    shape = frames[0].shape
    corr = Corrector(shape, np.uint8)
    it = {"i": 0}

    def nxt():
        it["i"] += 1
        return frames[it["i"] % len(frames)], models[it["i"] % len(models)]

    out = np.empty(shape, np.uint8)

    def zc():
        f, m = nxt()
        corr(f, m, out=out)

    models_k2 = zoom_models_k2(w, h, 64)

    def zc_k2():
        f, _ = nxt()
        corr(f, models_k2[it["i"] % len(models_k2)], out=out)

    plain = Corrector(shape, np.uint8, config=dataclasses.replace(corr.config, gather=False))

    def zc_nogather():
        f, m = nxt()
        plain(f, m, out=out)

    stack = np.stack(frames)
    bout = np.empty_like(stack)

    def zc_batch():
        i = it["i"] = it["i"] + 1
        corr.correct_batch(stack, [models[(i + k) % len(models)] for k in range(len(frames))], out=bout)

    dev_in = cla.to_device(corr.queue, frames[0])
    dev_out = cla.empty(corr.queue, shape, np.uint8)

    def zc_device():
        _, m = nxt()
        corr(dev_in, m, out=dev_out)
        corr.queue.finish()

    m0 = models[0]
    K, dist = opencv_camera(m0, w, h)
    map16 = cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_16SC2)
    map32 = cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_32FC1)

    def cv16():
        f, _ = nxt()
        cv2.remap(f, map16[0], map16[1], cv2.INTER_LINEAR, dst=out)

    def cv32():
        f, _ = nxt()
        cv2.remap(f, map32[0], map32[1], cv2.INTER_LINEAR, dst=out)

    def cv_init():
        f, m = nxt()
        Km, dm = opencv_camera(m, w, h)
        mx, my = cv2.initUndistortRectifyMap(Km, dm, None, Km, (w, h), cv2.CV_16SC2)
        cv2.remap(f, mx, my, cv2.INTER_LINEAR, dst=out)

    def cv_und():
        f, m = nxt()
        Km, dm = opencv_camera(m, w, h)
        cv2.undistort(f, Km, dm, dst=out)

    extra = {}
    for name in backends:
        other = Corrector(shape, np.uint8, backend=name)

        def zc_other(other=other):
            f, m = nxt()
            other(f, m, out=out)
        extra[f"zoomcorr_{name}"] = (zc_other, 1)

    def memcpy():
        np.copyto(out, nxt()[0])

    fns = {**extra, "memcpy": (memcpy, 1), "zoomcorr": (zc, 1), "zoomcorr_k2": (zc_k2, 1), "zoomcorr_nogather": (zc_nogather, 1),
           "zoomcorr_device": (zc_device, 1), "zoomcorr_batch": (zc_batch, len(frames)),
           "cv_remap_16sc2": (cv16, 1), "cv_remap_32fc1": (cv32, 1),
           "cv_initmap_remap": (cv_init, 1), "cv_undistort": (cv_und, 1)}
    res = interleaved_times(fns, rounds=repeats)
    peer = ffmpeg_lenscorrection(frames, m0, n_frames=16 if repeats < 10 else 64)
    if peer is not None:
        res["ffmpeg_lenscorrection"] = peer
    if with_twin:
        t = median_time(lambda: undistort_reference(*nxt()), repeats=3, warmup=1)
        res["numpy_twin"] = {"ms": t * 1e3, "fps": 1.0 / t}
    return res


def ffmpeg_exe():
    """An FFmpeg binary: imageio-ffmpeg's (pip), else the system's; None if neither."""
    import shutil

    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def ffmpeg_lenscorrection(frames, model, n_frames=64, runs=3):
    """FFmpeg's ``lenscorrection`` filter (k1, bilinear) on the same frames, per frame.

    FFmpeg runs as its own process on a raw file of the frames (planar, the
    filter's own formats, so no conversion is inserted), once with the
    filter and once with ``null``; the filter's cost per frame is the
    difference of the median wall times over ``n_frames`` frames. Its k1 is
    the first-order match of the division model's (``-k1`` times the squared
    half-diagonal; the filter's model is polynomial), so the work is
    comparable, not the pixels. Returns None without an FFmpeg binary.
    """
    import statistics
    import subprocess
    import tempfile
    import time

    exe = ffmpeg_exe()
    if exe is None:
        return None
    h, w = frames[0].shape[:2]
    gray = frames[0].ndim == 2
    fmt = "gray" if gray else "gbrp"
    planar = [f if gray else np.ascontiguousarray(f[..., [1, 0, 2]].transpose(2, 0, 1)) for f in frames]
    k1 = -model.k1 * (w * w + h * h) / 4
    lc = (f"lenscorrection=cx={(model.xc + 0.5) / w:.6f}:cy={(model.yc + 0.5) / h:.6f}:k1={k1:.6f}:k2=0"
          ":i=bilinear")
    loops = -(-n_frames // len(frames))
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "frames.raw"
        raw.write_bytes(b"".join(p.tobytes() for p in planar))

        def wall(vf):
            cmd = [exe, "-v", "error", "-nostdin", "-f", "rawvideo", "-pix_fmt", fmt, "-s", f"{w}x{h}",
                   "-stream_loop", str(loops - 1), "-i", str(raw), "-vf", vf, "-f", "null", "-"]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, timeout=600)
            return time.perf_counter() - t0

        times = {"null": [], "lens": []}
        for _ in range(runs):
            times["null"].append(wall("null"))
            times["lens"].append(wall(lc))
    frames_done = loops * len(frames)
    t_null, t_lens = statistics.median(times["null"]), statistics.median(times["lens"])
    per = max(t_lens - t_null, 1e-9) / frames_done
    return {"ms": per * 1e3, "fps": 1.0 / per, "ms_whole_process": t_lens / frames_done * 1e3,
            "filter": lc, "pix_fmt": fmt}


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ["zoomcorr", "zoomcorr_k2", "zoomcorr_nogather", "zoomcorr_batch", "zoomcorr_device",
            "cv_remap_16sc2", "cv_remap_32fc1",
            "cv_initmap_remap", "cv_undistort", "ffmpeg_lenscorrection"]
    cases = list(results)
    fig, ax = plt.subplots(figsize=(11, 4.5))
    width = 0.8 / len(keys)
    for i, k in enumerate(keys):
        ax.bar(np.arange(len(cases)) + i * width, [results[c].get(k, {"fps": 0})["fps"] for c in cases], width,
               label=k)
    ax.set_xticks(np.arange(len(cases)) + 0.4 - width / 2)
    ax.set_xticklabels(cases, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("frames / s (median)")
    ax.set_title("frame correction throughput (parameters change every frame for zoomcorr and cv per-frame maps)")
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    import cv2

    ap = argparse.ArgumentParser(prog="zoomcorr bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="720x576 only, few repetitions (a smoke run)")
    ap.add_argument("--sizes", default=None, help="comma-separated, e.g. 720x576,1920x1080")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--backend", action="append", choices=["vulkan"], default=[],
                    help="also time the corrector on this backend (zoomcorr_vulkan), beside OpenCL")
    add_output(ap, "corrector.json")
    args = ap.parse_args(argv)
    cv2.setNumThreads(os.cpu_count() or 1)
    sizes = args.sizes.split(",") if args.sizes else (["720x576"] if args.quick else list(SIZES))
    repeats = args.repeats or (5 if args.quick else 40)
    results = {}
    for size in sizes:
        if size not in SIZES:
            print(f"zoomcorr bench: unknown size {size!r}; expected one of {', '.join(SIZES)}", file=sys.stderr)
            return 2
        w, h = SIZES[size]
        for channels, fmt in ((1, "gray"), (3, "bgr")):
            key = f"{size} {fmt}"
            results[key] = bench_case(w, h, channels, repeats, with_twin=(size == "720x576"),
                                      backends=args.backend)
            r = results[key]
            print(f"{key:16s} zoomcorr {r['zoomcorr']['ms']:7.3f} ms ({r['zoomcorr']['fps']:7.1f} fps) | "
                  f"remap16 {r['cv_remap_16sc2']['ms']:7.3f} | initmap+remap {r['cv_initmap_remap']['ms']:7.3f}"
                  f" | device-only {r['zoomcorr_device']['ms']:7.3f} | batch {r['zoomcorr_batch']['ms']:7.3f}"
                  f" | k2 {r['zoomcorr_k2']['ms']:7.3f} | no gathers {r['zoomcorr_nogather']['ms']:7.3f}"
                  f" | ffmpeg lenscorrection {r.get('ffmpeg_lenscorrection', {}).get('ms', float('nan')):7.3f}"
                  + "".join(f" | {b} {r[f'zoomcorr_{b}']['ms']:7.3f}" for b in args.backend),
                  flush=True)
    ratios = {k: {"vs_remap_16sc2": v["cv_remap_16sc2"]["ms"] / v["zoomcorr"]["ms"],
                  "vs_remap_32fc1": v["cv_remap_32fc1"]["ms"] / v["zoomcorr"]["ms"],
                  "vs_initmap_remap": v["cv_initmap_remap"]["ms"] / v["zoomcorr"]["ms"],
                  "vs_undistort": v["cv_undistort"]["ms"] / v["zoomcorr"]["ms"],
                  "k2_cost": v["zoomcorr_k2"]["ms"] / v["zoomcorr"]["ms"],
                  "k2_vs_remap_16sc2": v["cv_remap_16sc2"]["ms"] / v["zoomcorr_k2"]["ms"],
                  "gathers_gain": v["zoomcorr_nogather"]["ms"] / v["zoomcorr"]["ms"],
                  "memcpys": v["zoomcorr"]["ms"] / v["memcpy"]["ms"],
                  "vs_ffmpeg_lenscorrection": (v["ffmpeg_lenscorrection"]["ms"] / v["zoomcorr"]["ms"]
                                               if "ffmpeg_lenscorrection" in v else None)}
              for k, v in results.items()}
    env = environment(Corrector((8, 8), np.uint8, backend="opencl").queue)
    data = {"environment": env, "results": results, "ratios": ratios,
            "command": "zoomcorr bench" + (" --quick" if args.quick else "")}
    out = write_json(args.output, data)
    plot(results, Path(args.output).with_suffix(".png"))
    print(json.dumps(ratios, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
