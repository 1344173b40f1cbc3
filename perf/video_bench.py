"""The whole video loop (decode + correct + encode) beside decode + encode alone, and its memory.

On one H.264 + AAC clip made from the real aerial photo (panning and
zooming over it), in interleaved rounds, the median wall time per frame of:

- ``decode``: PyAV decoding to arrays (the decoder's 4:2:0 planes), nothing else;
- ``decode_encode``: the same pipeline with the correction replaced by a
  copy (decode -> encode, the audio copied), the floor any corrector pays;
- ``zoomcorr``: ``correct_video`` with a calibration and a focal log (the
  zoom changing on every frame), decode + correct + encode overlapped, the
  4:2:0 planes corrected as decoded;
- ``zoomcorr_bgr``: the same through packed BGR (``planes=False``: a colour
  conversion each way, as an OpenCV-based loop does);
- ``ffmpeg_transcode`` / ``ffmpeg_lenscorrection``: the FFmpeg binary
  re-encoding the same clip with the same encoder settings, without and
  with its own ``lenscorrection`` filter (fixed parameters: FFmpeg cannot
  follow a zoom), the peer a user would otherwise reach for.

Memory: the peak resident size of a process that corrects a 720x576 clip
of ``--memory-frames`` frames, for two lengths (ten times apart): streaming
means the two peaks are about equal. (The encoder's look-ahead and threads
fill within the first ~100 frames; shorter clips end before that.)

Run: ``zoomcorr bench --video [--quick]``; writes ``perf/results/video.json``
and ``video.png`` (``-o DIR`` for another folder).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .common import add_output, environment, interleaved_times, save_figure, write_json

ENCODER = {"codec": "libx264", "preset": "fast", "crf": 18}


def flight_frames(w, h, n, seed=0):
    """``n`` frames of a synthetic zoom and pan over the real aerial photo, ``w x h``."""
    import cv2

    from ..demo import sample_path
    from ..host.imageio import read_image

    photo = read_image(sample_path())
    ph, pw = photo.shape[:2]
    out = []
    for i in range(n):
        t = i / max(n - 1, 1)
        zoom = 0.55 + 0.4 * np.sin(np.pi * t)                  # fraction of the photo shown
        cw, ch = zoom * pw, zoom * pw * h / w
        cx = pw / 2 + 0.15 * pw * np.sin(2 * np.pi * t)
        cy = ph / 2 + 0.1 * ph * np.cos(2 * np.pi * t)
        cy = min(max(cy, ch / 2), ph - ch / 2)
        M = np.array([[cw / w, 0, cx - cw / 2], [0, ch / h, cy - ch / 2]], np.float64)
        out.append(cv2.warpAffine(photo, M, (w, h), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT_101))
    return out


def make_clip(folder, w, h, n, fps=25):
    """An H.264 + AAC clip, its calibration (the paper camera, scaled) and a focal log over it."""
    from ..host.calibration import Calibration
    from .clips import write_video

    folder = Path(folder)
    # long clips repeat a 250-frame flight (the frames are held in memory to be written)
    frames = (flight_frames(w, h, min(n, 250)) * (-(-n // 250)))[:n]
    clip = write_video(folder / f"clip_{w}x{h}_{n}.mp4", frames, fps=fps, audio_hz=440)
    Calibration.paper_camera().save(folder / "lens.json")
    log = folder / f"log_{n}.csv"
    log.write_text("time_s,focal_mm\n" + "".join(f"{t:.3f},{f:.3f}\n" for t, f in
                                                 zip(np.linspace(0, n / fps, 50), np.geomspace(3, 50, 50))))
    return clip, folder / "lens.json", log


def _native(src):
    """Frames handed on in the decoder's own 4:2:0 format, as ``correct_video`` corrects them."""
    from ..host.stream.stage import PLANAR_420

    if src.native in PLANAR_420:
        src.pix_fmt = src.native
    return src


def _decode(clip):
    from ..host.stream.runner import Frame
    from ..host.stream.av import VideoSource

    src = _native(VideoSource(clip))
    try:
        return sum(1 for item in src if isinstance(item, Frame))
    finally:
        src.close()


def _decode_encode(clip, out):
    from ..host.imageio import output_file
    from ..host.stream.runner import run_pipeline
    from ..host.stream.av import VideoSink, VideoSource

    src = _native(VideoSource(clip))
    try:
        with output_file(out, suffixes=None) as tmp:
            sink = VideoSink(tmp, src, (src.width, src.height), src.pix_fmt, **ENCODER)
            try:
                return run_pipeline(src, lambda frame: frame.image, sink)
            finally:
                sink.close()
    finally:
        src.close()


def _zoomcorr(clip, out, lens, log, crop, planes=True):
    from ..host.calibration import Calibration
    from ..host.stream.av import correct_video

    return correct_video(clip, out, Calibration.load(lens), focal_log=log, crop=crop, progress=False,
                         planes=planes, **ENCODER)["frames"]


def _ffmpeg(clip, out, vf=None):
    from .corrector_bench import ffmpeg_exe

    cmd = [ffmpeg_exe(), "-v", "error", "-nostdin", "-y", "-i", str(clip)]
    cmd += ["-vf", vf] if vf else []
    cmd += ["-c:v", ENCODER["codec"], "-preset", ENCODER["preset"], "-crf", str(ENCODER["crf"]), "-c:a", "copy",
            str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=1200)


def time_loops(clip, lens, log, n, rounds, folder):
    from ..host.calibration import Calibration
    from .corrector_bench import ffmpeg_exe

    cal = Calibration.load(lens)
    import av

    with av.open(str(clip)) as c:
        w, h = c.streams.video[0].codec_context.width, c.streams.video[0].codec_context.height
    # the calibration is the 5:4 paper camera: a 16:9 clip shows its centred band
    crop = None if abs(w / h - cal.frame_size[0] / cal.frame_size[1]) < 0.01 else "center"
    m = cal.model_at(8.0, (w, h), crop=crop)[0]
    k1 = -m.k1 * (w * w + h * h) / 4
    lc = f"lenscorrection=cx={(m.xc + 0.5) / w:.5f}:cy={(m.yc + 0.5) / h:.5f}:k1={k1:.5f}:i=bilinear"
    fns = {"decode": lambda: _decode(clip),
           "decode_encode": lambda: _decode_encode(clip, folder / "copy.mp4"),
           "zoomcorr": lambda: _zoomcorr(clip, folder / "corrected.mp4", lens, log, crop),
           "zoomcorr_bgr": lambda: _zoomcorr(clip, folder / "corrected_bgr.mp4", lens, log, crop, planes=False)}
    if ffmpeg_exe():
        fns["ffmpeg_transcode"] = lambda: _ffmpeg(clip, folder / "ff.mp4")
        fns["ffmpeg_lenscorrection"] = lambda: _ffmpeg(clip, folder / "fflc.mp4", lc)
    # each run is a whole clip: no warm-up runs (the kernels are built and cached by then)
    return interleaved_times({k: (fn, n) for k, fn in fns.items()}, rounds=rounds, warmup=0)


# The peak (VmHWM) of the process's own address space: ru_maxrss would carry over the
# benchmark's own peak, from before the exec.
_MEMORY_SCRIPT = """
import sys
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.stream.av import correct_video
r = correct_video(sys.argv[1], sys.argv[2], Calibration.load(sys.argv[3]), focal_log=sys.argv[4], progress=False)
peak = [line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM")]
print(r["frames"], peak[0])
"""


def peak_memory(clip, lens, log, out):
    # PYTHONSAFEPATH: the installed package, not a checkout's folders in the current directory
    env = dict(os.environ, PYTHONSAFEPATH="1")
    r = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(clip), str(out), str(lens), str(log)],
                       capture_output=True, text=True, timeout=3600, env=env, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"memory run failed: {r.stderr.strip().splitlines()[-1:]}")
    frames, kib = r.stdout.split()[-2:]
    return {"frames": int(frames), "peak_rss_mib": int(kib) / 1024}


def plot(data, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 1.4]})
    loops = data["loops"]
    names = list(loops)
    colours = {"decode": "C7", "decode_encode": "C7", "zoomcorr": "C0", "zoomcorr_bgr": "C9"}
    ax.barh(names, [loops[k]["fps"] for k in names], color=[colours.get(k, "C3") for k in names])
    ax.invert_yaxis()
    ax.set_xlabel("frames / s (median, whole clip)")
    ax.set_title(f"{data['clip']['size']} H.264 + AAC, {data['clip']['frames']} frames", fontsize=10)
    mem = data["memory"]
    bx.bar([str(m["frames"]) for m in mem], [m["peak_rss_mib"] for m in mem], color="C0")
    bx.set_xlabel(f"frames in the {mem[0]['size']} clip")
    bx.set_ylabel("peak resident memory (MiB)")
    bx.set_title("memory against length", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="zoomcorr bench --video", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small clip, one round, short memory clips")
    ap.add_argument("--size", default=None, help="clip size WxH (default 1920x1080; quick 320x256)")
    ap.add_argument("--frames", type=int, default=None, help="clip length (default 150; quick 20)")
    ap.add_argument("--rounds", type=int, default=None, help="timed runs of each loop (default 3; quick 1)")
    ap.add_argument("--preset", default=ENCODER["preset"], help="x264 preset of every loop (default fast)")
    ap.add_argument("--memory-frames", type=int, default=None,
                    help="the shorter memory clip's length; the longer is 10x (default 300; quick 100)")
    ap.add_argument("--memory-size", default=None, help="memory clips' size (default 720x576; quick 320x256)")
    add_output(ap, "video.json")
    args = ap.parse_args(argv)
    ENCODER["preset"] = args.preset
    w, h = (int(v) for v in (args.size or ("320x256" if args.quick else "1920x1080")).split("x"))
    n = args.frames or (20 if args.quick else 150)
    rounds = args.rounds or (1 if args.quick else 3)
    short = args.memory_frames or (100 if args.quick else 300)
    mw, mh = (int(v) for v in (args.memory_size or ("320x256" if args.quick else "720x576")).split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clip, lens, log = make_clip(folder, w, h, n)
        loops = time_loops(clip, lens, log, n, rounds, folder)
        for k, v in loops.items():
            print(f"{k:22s} {v['ms']:8.2f} ms/frame  {v['fps']:7.1f} frames/s", flush=True)
        memory = []
        for frames in (short, 10 * short):
            c, lens_, lg = make_clip(folder, mw, mh, frames)
            memory.append(dict(peak_memory(c, lens_, lg, folder / f"mem_{frames}.mp4"), size=f"{mw}x{mh}"))
            print(f"memory: {frames} frames {mw}x{mh} -> peak RSS {memory[-1]['peak_rss_mib']:.0f} MiB", flush=True)
            c.unlink()
    from ..host.corrector import Corrector

    ratios = {"loop_vs_decode_encode": loops["zoomcorr"]["ms"] / loops["decode_encode"]["ms"],
              "bgr_loop_vs_planes": loops["zoomcorr_bgr"]["ms"] / loops["zoomcorr"]["ms"],
              "memory_long_vs_short": memory[1]["peak_rss_mib"] / memory[0]["peak_rss_mib"]}
    if "ffmpeg_lenscorrection" in loops:
        ratios["ffmpeg_lenscorrection_vs_zoomcorr"] = loops["ffmpeg_lenscorrection"]["ms"] / loops["zoomcorr"]["ms"]
        ratios["ffmpeg_transcode_vs_zoomcorr"] = loops["ffmpeg_transcode"]["ms"] / loops["zoomcorr"]["ms"]
    data = {"environment": environment(Corrector((8, 8), np.uint8).queue),
            "clip": {"size": f"{w}x{h}", "frames": n, "encoder": ENCODER, "audio": "aac"},
            "loops": loops, "memory": memory, "ratios": ratios,
            "command": "zoomcorr bench --video" + (" --quick" if args.quick else "") + " " + " ".join(argv or [])}
    out = write_json(args.output, data)
    plot(data, args.output.with_suffix(".png"))
    print(json.dumps(ratios, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
