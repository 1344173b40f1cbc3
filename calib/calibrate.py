"""Ground calibration of a zoom lens: the search on templates, then the zoom law."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..host.calibration import Calibration
from ..host.errors import InputError
from ..host.imageio import output_file
from .estimate import estimate
from .zoomfit import _candidates, fit_zoom_law, leave_one_out

MIN_SAMPLES = 3


def calibrate_templates(templates, kind="auto", focal_range_mm=None, progress=True, log=sys.stderr):
    """Estimate each template and fit the zoom law to the confident ones.

    Parameters
    ----------
    templates : sequence of (name, image, focal_mm)
        Template images (chessboards, parallel lines) and the focal length
        each was taken at, mm. All of one frame size.
    kind : str or dict
        Law kind(s), see :func:`zoomcorr.calib.fit_zoom_law`.
    focal_range_mm : (float, float), optional
        The lens's range, if wider than the templates'.
    progress : bool
        A progress line per template on ``log``.

    Returns
    -------
    Calibration
        Its samples list every template; those with ``confident: false``
        were left out of the fit.

    Raises
    ------
    InputError
        Fewer than 3 confident samples, or templates of different sizes.
    """
    samples, size = [], None
    n = len(templates)
    for i, (name, image, focal) in enumerate(templates):
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise InputError(f"template {name} is {w}x{h}, the others {size[0]}x{size[1]}")
        est = estimate(image)
        s = {"focal_mm": float(focal), "k1": est.k1, "k2": est.k2, "model": est.model_kind,
             "xc": est.xc, "yc": est.yc,
             "centre_std_px": float(max(est.xc_std, est.yc_std)),
             "confident": bool(est.confident), "source": str(name), "lines": est.lines,
             "residual_px": est.residual_rms, "border_std_px": est.border_std, "seconds": est.seconds}
        if not est.confident:
            s["reasons"] = est.reasons
        samples.append(s)
        if progress:
            state = "ok" if est.confident else "REFUSED: " + "; ".join(est.reasons)
            print(f"[{i + 1}/{n}] {name} @ {focal:g} mm: k1={est.k1:.4g} k2={est.k2:.4g} "
                  f"centre=({est.xc:.1f}, {est.yc:.1f}) "
                  f"{est.seconds:.2f} s {state}", file=log, flush=True)
    good = [s for s in samples if s["confident"]]
    if len(good) < MIN_SAMPLES:
        raise InputError(f"only {len(good)} of {len(samples)} templates gave a confident estimate; "
                         f"a zoom law needs at least {MIN_SAMPLES}")
    f = [s["focal_mm"] for s in good]
    law = fit_zoom_law(f, [s["k1"] for s in good], [s["xc"] for s in good], [s["yc"] for s in good],
                       kind=kind, focal_range_mm=focal_range_mm,
                       centre_std_px=[s["centre_std_px"] for s in good], k2=[s["k2"] for s in good],
                       frame_size=size)
    from .. import __version__
    return Calibration(size, law, samples, {"tool": f"zoomcorr {__version__}", "law_kind": kind,
                                            "templates": n, "used": len(good)})


def plot_law(calibration, path, reference=None):
    """k1(f), xc(f), yc(f): samples, the fitted law, leave-one-out residuals; PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    law = calibration.law
    good = [s for s in calibration.samples if s.get("confident")]
    bad = [s for s in calibration.samples if not s.get("confident")]
    lo, hi = law.focal_range_mm
    fs = np.linspace(lo, hi, 400)
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    for j, name in enumerate(("k1", "xc", "yc")):
        ax = axes[0, j]
        ax.plot(fs, getattr(law, name)(fs), "C0", lw=1.5,
                label=f"fit: {(law.choices or {}).get(name, '')}")
        if reference is not None:
            ax.plot(fs, getattr(reference, name)(fs), "k--", lw=0.9, label="reference law")
        ax.plot([s["focal_mm"] for s in good], [s[name] for s in good], "o", color="C1", label="samples")
        if bad:
            ax.plot([s["focal_mm"] for s in bad], [s[name] for s in bad], "x", color="C3", label="refused")
        ax.set_title(f"{name}(f)")
        ax.legend(fontsize=7)
        f = np.array([s["focal_mm"] for s in good])
        v = np.array([s[name] for s in good])
        order = np.argsort(f)
        label = (law.choices or {}).get(name)
        fitter = dict(_candidates(len(f), name, True)).get(label)
        if fitter is not None and len(f) >= 3:
            res = leave_one_out(f[order], v[order], fitter)
            axes[1, j].stem(f[order][1:-1], res)
        axes[1, j].axhline(0, color="k", lw=0.6)
        axes[1, j].set_title("leave-one-out residual", fontsize=8)
        axes[1, j].set_xlabel("focal length (mm)")
    fig.tight_layout()
    with output_file(path, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return Path(path)
