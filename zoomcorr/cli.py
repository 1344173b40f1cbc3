"""The ``zoomcorr`` command line.

Exit codes: 0 success, 2 bad usage or bad input (one line on stderr, no
traceback; ``--debug`` shows it), 1 internal error.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import warnings

import numpy as np

from .host.errors import InputError, ZoomcorrError

# argparse takes "-1e-6" for an option; let negative numbers in any notation
# through as values (k1 is negative for barrel distortion).
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _pair(text):
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers), got {text!r}") from None
    return x, y


def _fill(text):
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or one per channel (a,b,c), got {text!r}") from None
    return vals[0] if len(vals) == 1 else vals


def cmd_info(args):
    from .report import system_report

    print("\n".join(system_report()))
    return 0


def cmd_tune(args):
    from .host.cpu import cpu_line
    from .host.device import default_context
    from .host.pixels import CHANNELS
    from .host.tuner import cache_path, tune

    _, queue = default_context()
    print(f"tuning the corrector's kernel on {queue.device.name.strip()}; CPU: {cpu_line()}")
    dtype = np.dtype(args.dtype)
    channels = CHANNELS if args.channels is None else (args.channels,)
    results = []
    for cn in channels:
        print(f"{dtype} with {cn} channel{'s' if cn > 1 else ''}, {args.size[0]}x{args.size[1]} frames:")
        print(f"  {'shape':<36} {'build+first s':>13} {'ms k2=0':>8} {'ms k2!=0':>8} {'ms/frame':>9}")
        res = tune(dtype, cn, shape=(args.size[1], args.size[0]), save=not args.dry_run,
                   progress=lambda r: print(f"  {r['short']:<36} {r['build_s']:>13.2f} {r['ms_k1']:>8.2f} "
                                            f"{r['ms_k2']:>8.2f} {r['ms']:>9.2f}", flush=True))
        best = min(res["table"], key=lambda r: r["ms"])
        default = res["table"][0]
        print(f"  fastest: {best['short']} ({default['ms'] / best['ms']:.2f}x the device's default)")
        results.append(res)
    print(f"{'not kept (--dry-run)' if args.dry_run else f'kept in {cache_path()}'}")
    if args.json:
        print(json.dumps(results))
    return 0


def _crop(text):
    from .host.calibration import parse_crop

    try:
        return parse_crop(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _params(args, size=None, video=None):
    """(parameters, focal source or None) from --calib/--focal/--focal-log or --k1/--k2/--center.

    The parameters: a Calibration, or a DivisionModel (for frames of ``size``), or, without ``size``,
    a function of the frames' width and height giving one (the default centre is the frame's).
    """
    from .host.focal import focal_source
    from .host.model import DivisionModel

    given = [f"--{n}" for n in ("k1", "k2", "center") if getattr(args, n) is not None]
    if args.calib is not None:
        if given:
            raise InputError(f"{', '.join(given)} and --calib both give the parameters; use one or the other")
        from .host.calibration import Calibration

        source = getattr(args, "focal_source", None)
        if source is not None and video is None:
            raise InputError(f"--focal-source {source} reads a video's own metadata; "
                             + ("an image needs --focal" if getattr(args, "input", None) else
                                "raw frames carry none: the pipe takes --focal or --focal-log"))
        return Calibration.load(args.calib), focal_source(args.focal, args.focal_log, strict=args.strict,
                                                           source=source, video=video)
    if args.k1 is None:
        raise InputError("give --k1 [--k2] [--center], or --calib with --focal or --focal-log")
    focal_given = [n for n, v in (("--focal", args.focal), ("--focal-log", args.focal_log),
                                  ("--focal-source", getattr(args, "focal_source", None))) if v is not None]
    if focal_given or args.crop is not None:
        what = ", ".join(focal_given + (["--crop"] if args.crop is not None else []))
        raise InputError(f"{what} needs --calib; with --k1 the parameters are those of the frames as given")
    def model(w, h):
        xc, yc = args.center if args.center is not None else ((w - 1) / 2, (h - 1) / 2)
        return DivisionModel(args.k1, xc, yc, args.k2 or 0.0)

    return (model(*size) if size is not None else model), None


def cmd_correct(args):
    from pathlib import Path

    from .host.imageio import IMAGE_SUFFIXES, check_output_path, is_image_file, read_image, write_image
    from .host.stream.av import correct_video, is_url
    from .host.stream.stage import correct_image

    named_image = Path(args.input).suffix.lower() in IMAGE_SUFFIXES
    if is_url(args.input) or (Path(args.input).is_file() and not named_image and not is_image_file(args.input)):
        # a video (or a stream): anything FFmpeg opens that is not an image
        params, focal = _params(args, video=args.input)
        stats = correct_video(args.input, args.output, params, focal_log=focal, fit=args.fit, size=args.size,
                              crop=args.crop, fill=args.fill, codec=args.codec, crf=args.crf,
                              bitrate=args.bitrate, preset=args.preset, strict=args.strict,
                              progress=not args.quiet, backend=args.backend)
        focal_txt = f", at {stats['zoom_used']}" if stats["zoom_used"] else ""
        print(f"{args.input} -> {args.output}: {stats['frames']} frames {stats['size'][0]}x{stats['size'][1]} "
              f"{stats['codec']}, {stats['copied_streams']} other stream(s) copied, "
              f"{stats['frames_per_s']:.1f} frames/s (decode + correct + encode){focal_txt}")
        return 0
    check_output_path(args.output, args.input)
    img = read_image(args.input)
    h, w = img.shape[:2]
    params, _ = _params(args)
    t0 = time.perf_counter()
    out, model = correct_image(img, params, args.focal, fit=args.fit, size=args.size, crop=args.crop,
                               fill=args.fill, strict=args.strict, backend=args.backend)
    seconds = time.perf_counter() - t0
    write_image(args.output, out, inputs=[args.input])
    print(f"{args.input}: {w}x{h} -> {args.output}: {out.shape[1]}x{out.shape[0]} "
          f"({model}, fit={args.fit}, {seconds * 1e3:.1f} ms with the plan's build)")
    return 0


def cmd_pipe(args):
    from .host.stream.raw import correct_pipe

    w, h = args.size
    params, focal = _params(args, (w, h))
    n = correct_pipe(sys.stdin.buffer, sys.stdout.buffer, w, h, params, pix_fmt=args.pix_fmt, focal=focal,
                     fps=args.fps, crop=args.crop, fit=args.fit, fill=args.fill, strict=args.strict,
                     backend=args.backend)
    if not args.quiet:
        print(f"zoomcorr pipe: {n} frames {w}x{h} {args.pix_fmt}", file=sys.stderr)
    return 0


def cmd_calibrate(args):
    from pathlib import Path

    from .calib.calibrate import band_report, calibrate_templates, next_shots, plot_law
    from .host.imageio import read_image

    out = _check_json_output(args.output)
    options = {"kind": args.law, "focal_range_mm": args.focal_range, "progress": not args.quiet,
               "centre": args.center, "pattern": args.pattern, "sensor_width_mm": args.sensor_width}
    scene = None
    if not args.scene and (args.bands is not None or args.max_frames is not None or args.focal_source):
        raise InputError("--bands, --max-frames and --focal-source are for --scene (a flight); a sweep takes "
                         "--frames and --focal-log")
    if args.scene:
        from .calib.scene import calibrate_scene
        from .host.focal import focal_source

        if not args.video or not (args.focal_log or args.focal_source) or args.templates or args.folder:
            raise InputError("--scene calibrates from a flight alone: give --video FLIGHT (and its zoom: "
                             "--focal-log LOG or --focal-source klv|telemetry), no templates")
        if args.focal_range:
            raise InputError("--focal-range is for templates: a law from a flight reaches the bands it saw")
        given = {k: v for k, v in (("bands", args.bands), ("max_frames", args.max_frames)) if v is not None}
        for k, v in given.items():
            if v < 1:
                raise InputError(f"--{k.replace('_', '-')} must be at least 1, got {v}")
        focal = focal_source(focal_log=args.focal_log, source=args.focal_source, video=args.video)
        scene = calibrate_scene(args.video, focal, kind=args.law, progress=not args.quiet,
                                centre="fit" if args.center in ("fit", "search") else "fixed", **given)
        for line in scene.table():
            print(line)
        for line in scene.warnings:
            print(f"zoomcorr: warning: {scene.name}: {line}", file=sys.stderr)
        cal = scene.calibration
    elif args.video or args.focal_log:
        if not (args.video and args.focal_log):
            raise InputError("--video and --focal-log go together (the sweep and the focal length of its frames)")
        if args.templates or args.folder:
            raise InputError("give templates or --video with --focal-log, not both")
        from .calib.calibrate import calibrate_video
        from .host.focal import read_focal_log
        cal = calibrate_video(args.video, read_focal_log(args.focal_log), count=args.frames, **options)
    else:
        from .calib.calibrate import templates_from

        items = templates_from(args.templates, args.folder, args.focals)
        cal = calibrate_templates([(name, read_image(p), f) for name, p, f in items], **options)
    cal.save(out)
    plot = Path(args.plot) if args.plot else out.with_suffix(".png")
    shots = next_shots(cal, args.suggest)
    plot_law(cal, plot, shots=shots)
    if scene is not None:
        seen = sum(b.confident for b in scene.bands)
        print(f"{out}: law {cal.law.choices} from {seen} of {len(scene.bands)} bands of the flight, "
              f"{cal.law.describe_range()}; plot {plot}")
        for line in scene.not_seen:
            print(f"not seen (too few lines; the law holds its nearest end there): {line}")
        return 0
    used = sum(1 for s in cal.samples if s["confident"])
    print(f"{out}: law {cal.law.choices} from {used} of {len(cal.samples)} templates, "
          f"{cal.law.describe_range()}; plot {plot}")
    for line in band_report(cal, shots):
        print(line)
    return 0


def _size(text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 720x576), got {text!r}") from None
    if w < 2 or h < 2:
        raise argparse.ArgumentTypeError(f"frame size must be at least 2x2, got {text!r}")
    return w, h


def _count(text):
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a count of 0 or more, got {text!r}")
    return n


def _bitrate(text):
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kKmM]?)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected a bit rate such as 8M, 2500k or 800000, got {text!r}")
    return int(float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6}[m.group(2).lower()])


def _pattern(text):
    from .calib.grid import parse_pattern

    if text.lower() in ("auto", "none"):
        return text.lower()
    try:
        return parse_pattern(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_estimation(p):
    """Options of the estimation (estimate, calibrate)."""
    p.add_argument("--center", choices=["auto", "fit", "fixed", "search"], default="auto",
                   help="auto (default): fit the distortion centre where the data determine it, else hold it at "
                        "the image centre; fit: always fit it; fixed: always hold it (search: same as fit)")
    p.add_argument("--pattern", type=_pattern, default="auto", metavar="COLSxROWS|auto|none",
                   help="the chessboard's inner corners, e.g. 9x6; auto (default): find a chessboard and its size; "
                        "none: the voting search even on a chessboard")


def _add_encoding(p):
    """The output video's encoder options (correct, batch)."""
    p.add_argument("--codec", help="video encoder or family (libx264, h264, hevc, libsvtav1, mpeg4 ...; "
                                   "default: the input's family)")
    p.add_argument("--crf", type=float, help="constant rate factor (x264 default 18, x265 20)")
    p.add_argument("--bitrate", type=_bitrate, metavar="B", help="video bit rate, e.g. 8M or 2500k (instead of --crf)")
    p.add_argument("--preset", help="encoder preset (x264/x265 default: fast)")


def _add_params(p):
    """The options that give the distortion parameters (correct, pipe)."""
    p.add_argument("--k1", type=float, help="distortion coefficient, px^-2 (negative: barrel)")
    p.add_argument("--k2", type=float, help="second coefficient, px^-4 (default 0: the one-parameter model)")
    p.add_argument("--center", type=_pair, metavar="X,Y",
                   help="distortion centre in px (pixel (0,0) = centre of the top-left pixel); default: frame centre")
    p.add_argument("--calib", metavar="LENS.json", help="calibration file (zoom law)")
    p.add_argument("--focal", metavar="MM|hfov=DEG|zoom=POS",
                   help="focal length (mm) of the image or of every frame, or its field of view or zoom position")
    p.add_argument("--focal-log", metavar="LOG",
                   help="focal length per frame or time: CSV (frame or time_s, and focal_mm, hfov_deg or zoom) "
                        "or DJI SRT (focal_len)")
    p.add_argument("--crop", type=_crop, metavar="X,Y,W,H|center",
                   help="the part of the calibrated frame the input shows (then scaled to the input size)")
    p.add_argument("--focal-source", choices=("klv", "telemetry"),
                   help="the zoom from a video file's own metadata: klv (MISB ST 0601 field of view, tag 16, "
                        "matched by PTS) or telemetry (per-frame lens metadata, pip install telemetry-parser); "
                        "not for images or raw frames (pipe)")
    p.add_argument("--strict", action="store_true",
                   help="refuse focal lengths outside the calibrated range, and frames the focal log does not cover")
    p.add_argument("--fill", type=_fill, default=0.0, metavar="V[,V,V]",
                   help="value of pixels with no source (default 0)")
    _add_backend(p)


def _add_law(p):
    from .calib.zoomfit import KINDS

    p.add_argument("--law", default="auto", choices=("auto", *(k for k in KINDS if k != "auto")),
                   help="zoom law kind (default auto: for k1 and k2 the spline where the law stays inside "
                        "the templates' range and they are at most 5, from 6 the spline halfway to the form "
                        "with the smallest leave-one-out error, beyond the range that form; "
                        "table: linear between the samples; spline: shape-preserving cubic in 1/f; paper: "
                        "eqs. 15-17; inverse: polynomials in 1/f; rational: a / (f + b)^2 + c)")


def _add_model(p):
    from .calib.importers import MODEL_CHOICES

    p.add_argument("--model", choices=MODEL_CHOICES, default="best",
                   help="division model coefficients (default best: k2 only where it fits better)")


def _add_backend(p):
    from .host.backends import BACKENDS

    p.add_argument("--backend", choices=BACKENDS, help="where the kernel runs (default: ZOOMCORR_BACKEND, else auto: "
                                                      "a GPU through OpenCL or Vulkan, else OpenCL on the CPU)")


def _check_json_output(path):
    from pathlib import Path

    out = Path(path)
    if out.suffix.lower() != ".json":
        raise InputError(f"output {path!r} must end in .json")
    if not out.parent.resolve().is_dir():
        raise InputError(f"output folder {str(out.parent)!r} does not exist")
    return out


def _print_samples(cal):
    for s in cal.samples:
        print(f"  {s['focal_mm']:g} mm: {s['model']} k1 = {s['k1']:.6g} px^-2, k2 = {s['k2']:.6g} px^-4, "
              f"centre ({s['xc']:.2f}, {s['yc']:.2f}), fit residual {s['fit_residual_px']:.3f} px")


def cmd_import_lensfun(args):
    from .calib.importers import import_lensfun

    out = _check_json_output(args.output)
    cal = import_lensfun(args.lens, *args.size, db=args.db, kind=args.law, parameters=args.model)
    cal.save(out)
    worst = max(s["fit_residual_px"] for s in cal.samples)
    print(f"{out}: {cal.provenance['lens']}, {len(cal.samples)} focal lengths "
          f"{cal.law.focal_range_mm[0]:g}-{cal.law.focal_range_mm[1]:g} mm, law {cal.law.choices}, "
          f"division-model fit residual <= {worst:.3f} px")
    _print_samples(cal)
    return 0


def cmd_import_opencv(args):
    from .calib.importers import import_opencv
    from .host.focal import path_at_focal

    out = _check_json_output(args.output)
    w, h = args.size if args.size else (None, None)
    single = args.focal if len(args.inputs) == 1 else None
    items = [path_at_focal(t, "calibration", "cam.yaml@24 (or one file with --focal)", single)
             for t in args.inputs]
    cal = import_opencv(items, width=w, height=h, parameters=args.model, kind=args.law)
    cal.save(out)
    print(f"{out}: {len(cal.samples)} OpenCV calibration(s), {cal.frame_size[0]}x{cal.frame_size[1]}, "
          f"law {cal.law.choices}")
    _print_samples(cal)
    return 0


def cmd_export_opencv(args):
    from .host.calibration import Calibration

    cal = Calibration.load(args.calib)
    residual = cal.export_opencv(args.output, args.focal, strict=args.strict)
    print(f"{args.output}: K and D (k1, k2, p1, p2, k3) at {args.focal:g} mm; Brown's model against the "
          f"calibration's correction: largest difference {residual:.3f} px over the frame")
    return 0


def cmd_estimate(args):
    from .calib.estimate import estimate_joint
    from .calib.search import stderr_progress
    from .host.imageio import read_image

    images = [read_image(p) for p in args.input]
    progress = None if args.quiet else stderr_progress
    est = estimate_joint(images, centre=args.center, pattern=args.pattern, progress=progress, names=args.input)
    if not args.quiet:
        for p in est.per_image:
            print(f"{p['source']}: {p['method']}, {p['lines']} lines"
                  + (f", residual {p['residual_px']:.3f} px" if p["residual_px"] is not None else "")
                  + (" - DISAGREES with the others, left out" if p["disagrees"] else ""), file=sys.stderr)
    if args.save_diagnostics:
        from .calib.diagnostics import save_diagnostics
        save_diagnostics(images[0], est, args.save_diagnostics)
    if not est.confident:
        print("zoomcorr: warning: the estimate is not confident: " + "; ".join(est.reasons), file=sys.stderr)
    if args.json:
        print(json.dumps(est.to_dict()))
    else:
        k2 = f", k2 = {est.k2:.6g} px^-4" if est.k2 else " (k2 not needed)"
        what = f"{len(images)} images" if len(images) > 1 else args.input[0]
        print(f"{what}: k1 = {est.k1:.6g} px^-2{k2}, centre = ({est.xc:.2f}, {est.yc:.2f}) {est.centre_mode}, "
              f"{est.lines} lines ({est.method}), {est.inliers} points on them, "
              f"residual {est.residual_rms:.3f} px, {est.seconds:.2f} s")
        print("confident" if est.confident else "NOT confident: " + "; ".join(est.reasons))
    return 0


def cmd_bench(args):
    if args.search:
        from .perf.search_bench import main as bench_main
    elif args.video:
        from .perf.video_bench import main as bench_main
    elif args.gst:
        from .perf.gst_bench import main as bench_main
    elif args.batch:
        from .perf.batch_bench import main as bench_main
    else:
        from .perf.corrector_bench import main as bench_main
    return bench_main(args.rest)


#: ``zoomcorr check``'s exit status per verdict: the check ran, and this is what it found.
CHECK_EXIT = {"ok": 0, "drift": 4, "unknown": 5}
#: ... and where some of its flights could not be checked (the others were: see their tables).
CHECK_FAILED = 3


def _check_focal(args, video):
    """The focal source of one video for ``check`` (the keyword arguments of ``focal_source``): --focal,
    --focal-log (one video), --focal-logs DIR, --focal-source, or by default a log beside the video."""
    from .batch import focal_log_for, log_places

    if args.focal_log is not None and len(args.videos) > 1:
        raise InputError("--focal-log is one video's log; for several use --focal-logs DIR (logs named after "
                         "the videos) or --focal-source")
    given = [v is not None for v in (args.focal, args.focal_log, args.focal_logs, args.focal_source)]
    if sum(given) > 1:
        raise InputError("give at most one of --focal, --focal-log, --focal-logs and --focal-source")
    if args.focal is None and args.focal_log is None and args.focal_source is None:
        log = focal_log_for(video, args.focal_logs)
        if log is None:
            raise InputError(f"{video} has no focal log ({log_places(video, args.focal_logs)}); give --focal, "
                             f"--focal-log, --focal-logs or --focal-source")
        return {"focal_log": log, "strict": args.strict}
    return {"focal": args.focal, "focal_log": args.focal_log, "strict": args.strict, "source": args.focal_source,
            "video": video}


def cmd_check(args):
    import json
    from pathlib import Path

    from .calib.check import check_lines, check_video, plot, refined, table
    from .host.calibration import Calibration

    cal = Calibration.load(args.calib)
    if args.refine and not args.output:
        raise InputError("--refine writes a new calibration: give -o NEW.json")
    out = _check_json_output(args.output) if args.output else None
    if out is not None and not args.refine:
        raise InputError("-o is the refined calibration: give --refine too")
    focals = [_check_focal(args, video) for video in args.videos]
    options = {"bands": args.bands, "every": args.every, "max_frames": args.max_frames, "drift_px": args.drift}
    for name, v in (("--workers", args.workers), ("--every", args.every)):
        if v is not None and v < 1:
            raise InputError(f"{name} must be at least 1, got {v}")

    def report(c):
        for line in table(c):
            print(line, flush=True)
        for line in c.warnings:
            print(f"zoomcorr: warning: {c.name}: {line}", file=sys.stderr)

    def check_all(calibration, show=True):
        """Every video checked under ``calibration``: the checks, the failed ones, the pooled check."""
        if args.address or args.workers:
            from .batch import check_many

            checks, failed = check_many(args.videos, calibration, focals, address=args.address,
                                        workers=args.workers, progress=not args.quiet, **options)
            for video, why in failed.items() if show else ():
                print(f"zoomcorr: {video}: not checked: {why}", file=sys.stderr)
            if not checks:
                raise InputError(f"no flight could be checked ({len(failed)} failed, see above)")
            for c in checks if show else ():
                report(c)
        else:
            from .host.focal import focal_source

            checks, failed = [], {}
            for video, focal in zip(args.videos, focals):     # each table as soon as its video is done
                checks.append(check_video(video, calibration, focal_source(**focal), progress=not args.quiet,
                                          **options))
                if show:
                    report(checks[-1])
        whole = checks[0]
        if len(checks) > 1:
            pooled = [fl for c in checks for fl in c.lines_found]
            whole = check_lines(pooled, calibration, checks[0].size, f"all {len(checks)} flights", args.bands,
                                drift_px=args.drift)
            whole.duplicates = sum(c.duplicates for c in checks)
            whole.seconds = sum(c.seconds for c in checks)
        return checks, failed, whole

    checks, failed, whole = check_all(cal)
    size = checks[0].size
    if len(checks) > 1:
        for line in table(whole):
            print(line)
    plot_path = Path(args.plot or "zoomcorr-check.png")
    plot(checks if len(checks) > 1 else [whole], cal, plot_path, args.drift)
    print(f"plot {plot_path}")
    summary = whole.to_dict()
    if len(checks) > 1:
        summary["videos"] = [c.to_dict() for c in checks]
    if failed:
        summary["failed"] = failed
    if args.refine:
        new = refined(cal, whole, size, recheck=lambda c: check_all(c, show=False)[2],
                      flights=[c.name for c in checks])
        new.provenance["refined_from"] = str(args.calib)
        new.save(out)
        left = new.provenance.get("bands_left_out") or []
        print(f"{out}: refined with {len(new.provenance['refined_with_bands'])} band(s) of the flight in "
              f"{new.provenance['refine_rounds']} round(s)"
              + (f"; left out: {'; '.join(left)}" if left else ""))
        summary["refined"] = str(out)
    if args.json:
        print(json.dumps(summary))
    return CHECK_FAILED if failed else CHECK_EXIT[whole.verdict]


def cmd_batch(args):
    from .batch import SOME_FAILED, SUMMARY, correct_many

    options = {k: v for k, v in {"fit": args.fit, "crop": args.crop, "codec": args.codec, "crf": args.crf,
                                 "bitrate": args.bitrate, "preset": args.preset, "strict": args.strict or None,
                                 "backend": args.backend}.items()
               if v is not None}
    summary = correct_many(args.inputs, args.output, calib=args.calib, calib_map=args.calib_map, focal=args.focal,
                           focal_logs=args.focal_logs, focal_from=args.focal_source, address=args.address,
                           workers=args.workers,
                           threads=args.threads, options=options, segment_s=args.segment_seconds or None,
                           progress=not args.quiet)
    print(f"{args.output}: {summary['done']} corrected, {summary['skipped']} already done, {summary['failed']} "
          f"failed; {summary['frames']} frames in {summary['seconds']:.1f} s (summary: {SUMMARY})")
    return 0 if summary["ok"] else SOME_FAILED


def cmd_gst_plugin_path(args):
    from .gst import PLUGIN_PATH

    print(PLUGIN_PATH)
    return 0


def cmd_demo(args):
    from .demo import run_demo

    summary = run_demo(args.output)
    if args.json:
        print(json.dumps(summary))
        return 0
    from .demo import summary_lines

    print("\n".join(summary_lines(summary, args.output)))
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="zoomcorr",
        description="Real-time lens distortion correction for zoom cameras, on OpenCL.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("info", help="the devices and backends here, the one chosen, the CPU and the kernel in use",
                       description="List the OpenCL platforms and devices and the Vulkan adapters, the "
                                   "backend 'auto' would choose, the CPU and its vector ISA, the CPU kernel's "
                                   "shape (the tuner's or the device's default) and what a Corrector runs on.")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("tune", help="time the corrector kernel's shapes on this device and keep the fastest",
                       description="Time the tuned kernel's candidate shapes (runs per work-item, gathers, "
                                   "run width) on real-size frames with the parameters changing every frame, "
                                   "over a sweep with k2 = 0 and one with k2 != 0 (the score is the mean), "
                                   "print the table, and keep the fastest per pixel type and channel count in "
                                   "the tuning cache, which later processes read. Long jobs (video, pipe, "
                                   "GStreamer, batch) do this on their own at first use; ZOOMCORR_TUNE=0 "
                                   "turns that off.")
    p.add_argument("--dtype", choices=("uint8", "uint16", "float32"), default="uint8")
    p.add_argument("--channels", type=int, choices=(1, 3, 4), help="one channel count (default: 1, 3 and 4)")
    p.add_argument("--size", type=_size, default=(1920, 1080), metavar="WxH", help="frame size timed (1920x1080)")
    p.add_argument("--dry-run", action="store_true", help="print the table, keep nothing")
    p.add_argument("--json", action="store_true", help="the results as JSON on the last line")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("correct", help="undistort an image or a video (file or stream)",
                       description="Undistort an image (PNG, JPEG, TIFF, BMP) or a video with the division "
                                   "model x_u = c + (x_d - c) / (1 + k1 r_d^2 + k2 r_d^4): given --k1 [--k2] "
                                   "[--center], or --calib with --focal (or, for a video, --focal-log: CSV "
                                   "with frame or time_s and focal_mm, or DJI SRT telemetry). The input's kind "
                                   "is told by its content; a video is anything FFmpeg opens (files, .ts, "
                                   "rtsp://, udp://, srt:// ...). Videos stream: decode, correct and encode "
                                   "overlap, one frame at a time; the output keeps the input's codec family, "
                                   "timestamps, audio, data streams and metadata.")
    p.add_argument("input", metavar="IMAGE|VIDEO|URL", help="distorted image, video file or stream URL")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="corrected image or video (written to a temporary file, then renamed)")
    _add_params(p)
    p.add_argument("--fit", choices=["same", "full", "crop"], default="same",
                   help="output geometry: input size unchanged, canvas of every source pixel, "
                        "or largest valid rectangle scaled to the input size (default: same)")
    p.add_argument("--size", type=_size, metavar="WxH", help="output size with --fit full or crop")
    _add_encoding(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_correct)

    p = sub.add_parser("pipe", help="raw frames on stdin -> corrected raw frames on stdout",
                       description="Correct raw frames read from stdin and write them to stdout, nothing else "
                                   "(messages go to stderr): it sits between two FFmpeg processes, e.g. "
                                   "ffmpeg -i in.mp4 -f rawvideo -pix_fmt bgr24 - | zoomcorr pipe --size "
                                   "1920x1080 --calib lens.json --focal 8 | ffmpeg -f rawvideo -pix_fmt "
                                   "bgr24 -s 1920x1080 -r 25 -i - out.mp4")
    p.add_argument("--size", type=_size, required=True, metavar="WxH", help="frame size")
    from .host.stream.raw import PIX_FMTS
    from .host.stream.stage import PLANAR_420

    p.add_argument("--pix-fmt", default="bgr24", choices=[*PIX_FMTS, *PLANAR_420],
                   help="raw pixel format (default bgr24); 4:2:0 planes are corrected plane by plane")
    p.add_argument("--fps", type=float, help="frame rate, for a focal log keyed by time")
    _add_params(p)
    p.add_argument("--fit", choices=["same", "crop"], default="same",
                   help="same: input geometry; crop: largest valid rectangle over the calibrated range, "
                        "scaled to the frame size")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line on stderr")
    p.set_defaults(func=cmd_pipe)

    p = sub.add_parser("calibrate", help="calibrate a zoom lens from templates at one or several focal lengths",
                       description="Estimate the parameters at each focal length from its templates (chessboards "
                                   "by their corners and edges, line grids and straight-edged scenes by the voting "
                                   "search; several "
                                   "images of one focal length jointly), leave out the ones that are not confident, "
                                   "fit the zoom law and write the calibration file and a plot of the law.")
    p.add_argument("templates", nargs="*", metavar="TEMPLATE@FOCAL",
                   help="e.g. board_4.1.png@4.1 (mm), board.png@hfov=33.5 (degrees) or board.png@zoom=0.42 "
                        "(a zoom position): the law is keyed by what the tags give; repeat a tag for several "
                        "shots of one zoom setting")
    p.add_argument("--folder", help="folder of templates (with --focals)")
    p.add_argument("--focals", metavar="CSV", help="CSV with columns file and one of focal_mm, hfov_deg, zoom "
                                                   "(with --folder)")
    p.add_argument("--sensor-width", type=float, metavar="MM",
                   help="the sensor's width (of the calibrated frame), kept in the file: a law keyed by focal "
                        "length then takes fields of view (KLV) and the other way round")
    p.add_argument("--video", metavar="SWEEP", help="a zoom sweep filmed in front of a template (with --focal-log)")
    p.add_argument("--focal-log", metavar="LOG", help="the sweep's focal lengths: CSV (frame or time_s, focal_mm) "
                                                      "or DJI SRT")
    p.add_argument("--frames", type=int, default=12, metavar="N",
                   help="frames picked from the sweep: the sharpest in each of N bands of the focal range (default 12)")
    p.add_argument("--scene", action="store_true",
                   help="the video is a flight over a scene with straight lines, not a template sweep: the law "
                        "from the scene's lines pooled per band of zoom, then what the frames' views say it "
                        "leaves added (with --video, and --focal-log or --focal-source)")
    p.add_argument("--bands", type=int, metavar="N",
                   help="with --scene: bands of zoom the flight is cut into (default 8)")
    p.add_argument("--focal-source", choices=("klv", "telemetry"),
                   help="with --scene, instead of --focal-log: the flight's own metadata gives each frame's zoom "
                        "(MISB ST 0601 KLV, or the camera's lens metadata)")
    p.add_argument("--max-frames", type=int, metavar="N",
                   help="with --scene: frames sampled over the flight (default 160)")
    _add_estimation(p)
    p.add_argument("-o", "--output", required=True, metavar="LENS.json", help="calibration file to write")
    _add_law(p)
    p.add_argument("--focal-range", type=_pair, metavar="LO,HI",
                   help="the lens's range if wider than the templates' (in the templates' key: mm, degrees "
                        "or zoom positions)")
    p.add_argument("--plot", metavar="PNG", help="plot of the law (default: beside the output)")
    p.add_argument("--suggest", type=_count, default=2, metavar="N",
                   help="name the N focal lengths (readings) whose templates would shrink the law's worst band "
                        "most (default 2; 0: none)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("estimate", help="estimate k1, k2 and the centre from one image's straight lines (or several)",
                       description="Estimate the division model (k1, k2, xc, yc) of one image, or of several "
                                   "of one focal length jointly: a chessboard by its corners and edges, other "
                                   "scenes by the edge-voting search, then least-squares fits of the lines' "
                                   "straightness.")
    p.add_argument("input", nargs="+", metavar="IMAGE",
                   help="distorted image with straight edges or a chessboard; several of one focal length are "
                        "estimated jointly")
    _add_estimation(p)
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on the last line of stdout")
    p.add_argument("--save-diagnostics", metavar="DIR",
                   help="write edges, lines, corrected image and votes-against-k1 PNGs to DIR")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress indicator on stderr")
    p.set_defaults(func=cmd_estimate)

    p = sub.add_parser("import-lensfun", help="a calibration from lensfun's database",
                       description="Convert a zoom lens of lensfun's database (Debian's liblensfun-data-v1, "
                                   "or --db PATH) to the division model at a frame size, per focal length, "
                                   "and fit the zoom law (--law, as calibrate's).")
    p.add_argument("lens", metavar='"MAKER MODEL"', help="words that the lens's maker and model contain")
    p.add_argument("--size", type=_size, required=True, metavar="WxH", help="frame size, e.g. 720x576")
    p.add_argument("--db", help="lensfun XML file or folder")
    _add_model(p)
    _add_law(p)
    p.add_argument("-o", "--output", required=True, metavar="LENS.json")
    p.set_defaults(func=cmd_import_lensfun)

    p = sub.add_parser("import-opencv", help="a calibration from OpenCV YAMLs at one or several focal lengths",
                       description="Convert OpenCV calibrations (camera_matrix or K, distortion_coefficients "
                                   "or D) to the division model, the radial part fitted over the frame; "
                                   "several files at several focal lengths give one zoom law.")
    p.add_argument("inputs", nargs="+", metavar="CALIB.yaml[@FOCAL_MM]")
    p.add_argument("--focal", type=float, metavar="MM", help="the focal length of a single file")
    p.add_argument("--size", type=_size, metavar="WxH", help="frame size, if the files have none")
    _add_model(p)
    _add_law(p)
    p.add_argument("-o", "--output", required=True, metavar="LENS.json")
    p.set_defaults(func=cmd_import_opencv)

    p = sub.add_parser("export-opencv", help="write an OpenCV K/D YAML approximating a calibration",
                       description="Fit OpenCV's radial model (K, D = k1, k2, 0, 0, k3) to the calibration's "
                                   "correction at one focal length and write it as an OpenCV FileStorage "
                                   "YAML, with the largest difference over the frame.")
    p.add_argument("calib", metavar="LENS.json")
    p.add_argument("--focal", type=float, required=True, metavar="MM")
    p.add_argument("--strict", action="store_true", help="refuse a focal length outside the calibrated range")
    p.add_argument("-o", "--output", required=True, metavar="CAMERA.yaml")
    p.set_defaults(func=cmd_export_opencv)

    p = sub.add_parser("bench", help="benchmark the corrector (or the search) against OpenCV",
                       description="Throughput of the corrector against OpenCV on the same frames "
                                   "(perf/corrector_bench.py), or with --search the estimation "
                                   "benchmark (perf/search_bench.py). Other options go to the benchmark; "
                                   "'zoomcorr bench -- --help' lists them.")
    p.add_argument("--search", action="store_true", help="run the search benchmark instead")
    p.add_argument("--video", action="store_true",
                   help="run the video-loop benchmark instead (decode + correct + encode, memory)")
    p.add_argument("--gst", action="store_true",
                   help="run the GStreamer element's benchmark instead (needs GStreamer, see README)")
    p.add_argument("--batch", action="store_true", help="run the batch benchmark on Ray (1 and 2 workers)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (e.g. --quick)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("batch", help="correct many videos on Ray (this machine or a cluster)",
                       description="Correct many videos in parallel on Ray: a local Ray on this machine's cores, "
                                   "or a running cluster (--address). Each output keeps its input's name in "
                                   "OUTDIR; a manifest there makes a rerun skip what is done and redo what "
                                   "changed; a bad input fails alone. Exit 0 when every input is corrected or "
                                   "already was, 3 when some failed (zoomcorr-batch.json says which and why).")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="video files, or folders of them")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (created)")
    p.add_argument("--calib", metavar="LENS.json", help="one calibration for every video")
    p.add_argument("--calib-map", metavar="MAP.csv", help="CSV with columns video, calib (one per video)")
    p.add_argument("--focal", metavar="MM|hfov=DEG|zoom=POS", help="one focal length (or reading) for every frame")
    p.add_argument("--focal-logs", metavar="DIR",
                   help="folder of focal logs named after the videos (NAME.SRT or NAME.csv); default: beside each")
    p.add_argument("--focal-source", choices=("klv", "telemetry"),
                   help="each video's own metadata instead of a log: klv (MISB ST 0601) or telemetry")
    p.add_argument("--address", metavar="HOST:PORT", help="a running Ray cluster (default: a local Ray)")
    p.add_argument("--workers", type=int, help="worker processes (default: CPUs / --threads)")
    p.add_argument("--threads", type=int, default=1, help="threads per worker (default 1)")
    p.add_argument("--segment-seconds", type=float, default=60.0, metavar="S",
                   help="split videos at least 2 S long at keyframes into parts of about S seconds, corrected "
                        "in parallel and joined by stream copy (default 60; 0: one job per video)")
    p.add_argument("--fit", choices=["same", "full", "crop"])
    p.add_argument("--crop", type=_crop, metavar="X,Y,W,H|center",
                   help="the part of the calibrated frame the videos show (then scaled to their size)")
    _add_encoding(p)
    p.add_argument("--strict", action="store_true", help="refuse focal lengths outside the calibrated range")
    _add_backend(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (progress lines still go to a log)")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("check", help="check a calibration against flights: the frames' views and scene lines "
                                     "per band of zoom",
                       description="Sample frames across each flight (every N-th, near-duplicates and frames "
                                   "without lines skipped), group them into bands of zoom, and measure per band the "
                                   "distortion left after the calibration's correction: from the band's frames "
                                   "tracked in pairs (no homography maps one view onto another under a wrong "
                                   "correction), else from the scene's lines pooled over the band's frames. A table per video (and one for all), a plot of "
                                   "the residual against zoom, --json: one JSON object on the last line. Exit 0: "
                                   "ok; 4: drift in some band; 5: no band had enough lines; 3: some video could not be "
                                   "checked (the others were); 2: bad input.")
    p.add_argument("videos", nargs="+", metavar="VIDEO", help="flight videos")
    p.add_argument("--calib", required=True, metavar="LENS.json", help="the calibration to check")
    p.add_argument("--focal", metavar="MM|hfov=DEG|zoom=POS", help="one focal length for every frame")
    p.add_argument("--focal-log", metavar="LOG", help="the video's focal log (CSV or DJI SRT; one video)")
    p.add_argument("--focal-logs", metavar="DIR", help="folder of logs named after the videos")
    p.add_argument("--focal-source", choices=("klv", "telemetry"), help="the videos' own metadata")
    p.add_argument("--bands", type=int, default=6, metavar="N", help="bands of zoom (default 6)")
    p.add_argument("--every", type=int, metavar="N", help="sample every N-th frame (default: about --max-frames)")
    p.add_argument("--max-frames", type=int, default=240, metavar="N",
                   help="frames sampled per video without --every (default 240)")
    p.add_argument("--drift", type=float, default=0.4, metavar="PX",
                   help="a confident band whose residual exceeds this has drifted (default 0.4 px)")
    p.add_argument("--refine", action="store_true", help="fold the confident bands into a new law (with -o)")
    p.add_argument("-o", "--output", metavar="NEW.json", help="the refined calibration (with --refine)")
    p.add_argument("--plot", metavar="PNG", help="residual against zoom (default zoomcorr-check.png)")
    p.add_argument("--strict", action="store_true", help="refuse frames the focal log does not cover")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    p.add_argument("--address", metavar="HOST:PORT",
                   help="check the flights in parallel on this Ray cluster (the videos at the same paths there)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="check the flights in parallel on N Ray workers (a local Ray, loopback only, without "
                        "--address)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("gst-plugin-path", help="print the folder to add to GST_PLUGIN_PATH (the element)",
                       description="Print the folder holding zoomcorr's GStreamer element (python/zoomcorr_filter.py) "
                                   "for GST_PLUGIN_PATH. The element needs Debian's python3-gst-1.0 and "
                                   "gstreamer1.0-python3-plugin-loader, and zoomcorr importable by the system "
                                   "Python (README: GStreamer).")
    p.set_defaults(func=cmd_gst_plugin_path)

    p = sub.add_parser("demo", help="run the main job on the built-in camera",
                       description="Calibrate the paper's camera from rendered chessboard templates, correct a "
                                   "synthetic zoom flight over the shipped aerial photo, and write the "
                                   "calibration, the videos, before/after pictures and a summary.")
    p.add_argument("-o", "--output", default="demo-out", metavar="DIR", help="output folder (default demo-out)")
    p.add_argument("--json", action="store_true", help="the summary as one JSON line instead of three lines")
    p.set_defaults(func=cmd_demo)
    for prs in [parser, *sub.choices.values()]:
        prs._negative_number_matcher = _NEGATIVE_NUMBER
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings as one clean line on stderr (``--debug`` shows Python's own form)."""
    print(f"zoomcorr: warning: {str(message).splitlines()[0]}", file=file or sys.stderr)


def main(argv=None):
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    # `bench` hands every option after it to the benchmark itself
    cmd_at = next((i for i, a in enumerate(argv) if not a.startswith("-")), None)
    if cmd_at is not None and argv[cmd_at] == "bench" and "-h" not in argv[cmd_at + 1:2 + cmd_at] \
            and "--help" not in argv[cmd_at + 1:2 + cmd_at]:
        rest = argv[cmd_at + 1:]
        kinds = ("--search", "--video", "--gst", "--batch")
        picks = [a for a in kinds if a in rest]
        args = parser.parse_args(argv[:cmd_at + 1] + picks)
        args.rest = [a for a in rest if a not in (*kinds, "--")]
    else:
        args = parser.parse_args(argv)
    if args.debug:
        os.environ["ZOOMCORR_DEBUG"] = "1"      # the kernel compiler's output too (host/device.py)
    else:
        warnings.showwarning = _one_line_warning
    try:
        rc = args.func(args)
        sys.stdout.flush()      # here, where a closed pipe is caught, not at the interpreter's exit
        return rc
    except KeyboardInterrupt:
        print("zoomcorr: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # stdout closed early (zoomcorr ... | head): the reader wanted no more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at exit
        return 141
    except (InputError, ZoomcorrError) as exc:
        if args.debug:
            raise
        print(f"zoomcorr: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2 if isinstance(exc, InputError) else 1
    except Exception as exc:  # an internal error: say so, keep the traceback behind --debug
        if args.debug:
            raise
        print(f"zoomcorr: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
