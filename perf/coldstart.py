"""Cold and warm start: a new process's first corrected 1080p frame, and a whole ``zoomcorr correct``.

Each case runs in a new process with every cache empty (PoCL's kernels,
pyopencl's programs, zoomcorr's tuning and Vulkan probe: fresh folders
through ``POCL_CACHE_DIR``, ``XDG_CACHE_HOME`` and ``ZOOMCORR_CACHE_DIR``), then
again with the caches it filled. Run: ``python -m zoomcorr.perf.coldstart
[--repeats N]``; writes ``perf/results/coldstart.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .common import add_output, environment, finish_figure, write_json

#: The API case, timed inside the child: import, plan (every build), first frame.
API = """
import json, time
t0 = time.perf_counter()
import numpy as np
import zoomcorr
t1 = time.perf_counter()
corr = zoomcorr.Corrector((1080, 1920, 3), np.uint8)
t2 = time.perf_counter()
corr(np.zeros((1080, 1920, 3), np.uint8), zoomcorr.DivisionModel(-1e-7, 959.5, 539.5))
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "plan_s": t2 - t1, "first_frame_s": t3 - t2, "total_s": t3 - t0}))
"""


#: The machine's yardstick: PoCL building and launching a one-line kernel with an empty cache (what a
#: shared machine's drift does to every build shows here first).
YARDSTICK = """
import json, time
import pyopencl as cl
ctx = cl.create_some_context(False); q = cl.CommandQueue(ctx)
t0 = time.perf_counter()
prg = cl.Program(ctx, "__kernel void k(__global float *a) { a[get_global_id(0)] *= 2.f; }").build()
buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, 4096)
prg.k(q, (1024,), (64,), buf); q.finish()
print(json.dumps({"total_s": time.perf_counter() - t0}))
"""


def _caches(root):
    return {"POCL_CACHE_DIR": str(root / "pocl"), "XDG_CACHE_HOME": str(root / "xdg"),
            "ZOOMCORR_CACHE_DIR": str(root / "zoomcorr")}


def _api(env):
    r = subprocess.run([sys.executable, "-c", API], capture_output=True, text=True, env=env, timeout=600,
                       check=True)
    return {**json.loads(r.stdout.strip().splitlines()[-1]), "stderr": r.stderr}


def _cli(env, image, out):
    exe = str(Path(sys.executable).parent / "zoomcorr")
    out.unlink(missing_ok=True)
    t0 = time.perf_counter()
    r = subprocess.run([exe, "correct", str(image), "-o", str(out), "--k1", "-1e-7"], capture_output=True,
                       text=True, env=env, timeout=600, check=True)
    return {"total_s": time.perf_counter() - t0, "stdout": r.stdout.strip(), "stderr": r.stderr}


def plot(summary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels = {"api": "first 1080p frame (API)", "cli": "zoomcorr correct (1080p image)"}
    summary = {c: s for c, s in summary.items() if c in labels}
    for i, (case, s) in enumerate(summary.items()):
        ax.scatter([i - 0.1] * len(s["cold_s"]), s["cold_s"], color="tab:blue", label="caches empty" if i == 0 else None)
        ax.scatter([i + 0.1] * len(s["warm_s"]), s["warm_s"], color="tab:orange", label="caches filled" if i == 0 else None)
    ax.set_xticks(range(len(summary)))
    ax.set_xticklabels([labels[c] for c in summary], fontsize=8)
    ax.set_ylabel("seconds, whole new process")
    ax.set_ylim(bottom=0)
    finish_figure(fig, ax, "cold and warm start", path)


def main(argv=None):
    import cv2

    from ..demo import sample_path
    from ..host.imageio import read_image

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="cold/warm pairs per case (default 3)")
    add_output(ap, "coldstart.json")
    args = ap.parse_args(argv)
    rows = {"api": [], "cli": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        image = tmp / "photo1080.png"
        cv2.imwrite(str(image), cv2.resize(read_image(sample_path("aero1.jpg")), (1920, 1080)))
        for i in range(args.repeats):
            for case in ("api", "cli"):
                root = tmp / f"{case}{i}"
                env = {**{k: v for k, v in os.environ.items() if k not in ("PYOPENCL_NO_CACHE",)}, **_caches(root)}
                run = (lambda e, c=case: _api(e) if c == "api" else _cli(e, image, tmp / "out.png"))
                cold, warm = run(env), run(env)
                rows[case].append({"cold": cold, "warm": warm})
                print(f"{case} {i}: cold {cold['total_s']:.2f} s, warm {warm['total_s']:.2f} s; stderr "
                      f"{'empty' if not (cold['stderr'] or warm['stderr']) else 'NOT empty'}", flush=True)
    yard = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            env = {**os.environ, **_caches(Path(tmp) / f"y{i}")}
            r = subprocess.run([sys.executable, "-c", YARDSTICK], capture_output=True, text=True, env=env,
                               timeout=300, check=True)
            yard.append(round(json.loads(r.stdout.strip().splitlines()[-1])["total_s"], 3))
    summary = {case: {"cold_s": [round(r["cold"]["total_s"], 3) for r in v],
                      "warm_s": [round(r["warm"]["total_s"], 3) for r in v],
                      "stderr_empty": all(not (r["cold"]["stderr"] or r["warm"]["stderr"]) for r in v)}
               for case, v in rows.items()}
    summary["yardstick_trivial_kernel_s"] = yard
    data = {"environment": environment(), "summary": summary, "runs": rows,
            "command": "python -m zoomcorr.perf.coldstart"}
    print(json.dumps(summary, indent=1))
    out = write_json(args.output, data)
    plot(summary, Path(out).with_suffix(".png"))
    print(f"wrote {out}")
    return 0 if all(summary[c]["stderr_empty"] for c in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
