"""Do a flight's frames agree with each other under a calibration? Points tracked between frames of a band.

From a flying camera the scene is close to a plane (or the camera turns about
its own centre), so two frames of it are related by a homography once the lens
is corrected. A wrong correction leaves each frame's points displaced by the
lens's bend at where they fall in that frame; as the zoom and the view move,
the same scene point falls elsewhere in the next frame, and no homography maps
one frame's points onto the other's. The scene's own shape does not enter: an
edge that curves in the scene curves alike in every frame, which is what
misleads a plumb-line fit of one frame.

Per frame (:func:`features`): ORB features (to find how two frames overlap)
and corners found to a fraction of a pixel. Per pair of frames in a band of
zoom (:func:`track_pairs`): the ORB matches give a first homography, the wider
frame is warped onto the narrower by it, and every corner of the narrower is
followed into the warped frame by pyramidal Lucas-Kanade and mapped back
(the warp only brings the two views to one scale: the points are the frames'
own). Per band (:func:`flight_views`): one term added to the calibration's k1
and one to its k2 at every frame (px of correction at the half-diagonal),
and how each changes across the band, fitted to all the band's tracked
points with each pair's homography refitted (variable projection, Huber
weights); its uncertainty a jackknife over groups of frames. Then the
distortion centre's move, shared by every band, fitted with them all: most
of what a moved centre displaces a homography absorbs, which no band's
lines or views alone tell apart, but the rest is the same move in every
frame of the flight. It is kept where the flight determines it.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..host.model import DivisionModel
from .metrics import model_difference

#: ORB features per frame (for the first homography of a pair) and corners tracked.
ORB_FEATURES, CORNERS = 500, 500
#: A pair counts with at least this many tracked points that a homography maps within RANSAC_PX (px):
#: wide in the first round (a far-off calibration displaces the frame's corners by pixels, and a tight
#: threshold would keep only the middle, where it is right), tighter in each round after.
MIN_PAIR_MATCHES, RANSAC_PX = 15, (4.0, 1.0)
#: Lucas-Kanade's window (px), pyramid levels above the frame, iterations.
LK_WINDOW, LK_LEVELS, LK_ITERATIONS = 11, 1, 10
#: A band's views are measured from at least this many pairs.
MIN_PAIRS = 8
#: The jackknife leaves out every k-th frame's pairs in turn, k = this.
JACKKNIFE_GROUPS = 5
#: Residuals beyond this many robust standard deviations are weighted down (Huber).
HUBER = 3.0
#: Gauss-Newton iterations at each RANSAC_PX threshold.
ITERATIONS = 2
#: Points this close to a frame's border (px) are not tracked.
BORDER_PX = 8


def _cv2():
    """OpenCV, its own OpenCL use turned off: its small calls here gain nothing from it, and its first
    look for an OpenCL platform, made from a worker thread, can leave pyopencl's loader finding none."""
    import cv2

    cv2.ocl.setUseOpenCL(False)
    return cv2


@dataclass
class Features:
    """What a frame needs to be tracked: its grey levels (dropped once its pairs are tracked), ORB
    features and descriptors, corners."""

    grey: np.ndarray
    keys: np.ndarray
    descriptors: np.ndarray
    corners: np.ndarray


def features(image):
    """:class:`Features` of a frame."""
    cv2 = _cv2()

    image = np.asarray(image)
    grey = image if image.ndim == 2 else cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    if grey.dtype != np.uint8:
        grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    keys, desc = cv2.ORB_create(nfeatures=ORB_FEATURES).detectAndCompute(grey, None)
    corners = cv2.goodFeaturesToTrack(grey, CORNERS, 0.01, 7)
    if corners is None:
        corners = np.zeros((0, 2), np.float32)
    else:
        corners = cv2.cornerSubPix(grey, corners, (4, 4), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)).reshape(-1, 2)
    return Features(grey, np.array([k.pt for k in keys], np.float64).reshape(-1, 2), desc, corners)


def tracked(a, b):
    """Corners of :class:`Features` ``a`` followed into ``b`` (``a`` the narrower view): (pa, pb) in the
    frames' px, or None where the two do not overlap."""
    cv2 = _cv2()

    if a.descriptors is None or b.descriptors is None or \
            min(len(a.keys), len(b.keys), len(a.corners)) < 2 * MIN_PAIR_MATCHES:
        return None
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a.descriptors, b.descriptors, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
    if len(good) < MIN_PAIR_MATCHES:
        return None
    hom, mask = cv2.findHomography(a.keys[[m.queryIdx for m in good]], b.keys[[m.trainIdx for m in good]],
                                   cv2.RANSAC, 4.0)
    if hom is None or mask.sum() < MIN_PAIR_MATCHES:
        return None
    h, w = a.grey.shape
    warped = cv2.warpPerspective(b.grey, hom, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    p0 = a.corners.astype(np.float32).reshape(-1, 1, 2)
    p1, status, _ = cv2.calcOpticalFlowPyrLK(
        a.grey, warped, p0, p0.copy(), winSize=(LK_WINDOW, LK_WINDOW), maxLevel=LK_LEVELS,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, LK_ITERATIONS, 0.01),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    ok = status.ravel() == 1
    pa = p0.reshape(-1, 2)[ok].astype(np.float64)
    pb = cv2.perspectiveTransform(p1.reshape(-1, 1, 2)[ok].astype(np.float64), hom).reshape(-1, 2)
    hb, wb = b.grey.shape
    inside = np.all((pb >= BORDER_PX) & (pb <= [wb - 1 - BORDER_PX, hb - 1 - BORDER_PX]), axis=1)
    return (pa[inside], pb[inside]) if inside.sum() >= MIN_PAIR_MATCHES else None


def band_pairs(frames):
    """Index pairs of ``frames`` (each with ``x`` and ``index``) to track: each frame with the one half the
    band away in zoom (the largest change of scale that still overlaps) and the one two frames on in time
    (views that overlap for certain)."""
    n = len(frames)
    pairs = set()
    for key, off in (("x", n // 2), ("index", 2)):
        order = np.argsort([getattr(f, key) for f in frames], kind="stable")
        for a in range(n):
            b = (a + off) % n
            if a != b:
                pairs.add((int(min(order[a], order[b])), int(max(order[a], order[b]))))
    return sorted(pairs)


def track_pairs(groups, workers=None):
    """Track the pairs of each group of frames (a band: objects with ``features``, ``x``, ``index`` and a
    list ``matches``): each tracked pair is appended to its first frame's ``matches`` as (other frame, its
    points, the other's points); then every frame's grey levels are dropped."""
    jobs = []
    for frames in groups:
        frames = [f for f in frames if f.features is not None]
        for i, j in band_pairs(frames):
            a, b = (frames[i], frames[j]) if frames[i].x >= frames[j].x else (frames[j], frames[i])
            jobs.append((a, b))
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        for (a, b), found in zip(jobs, pool.map(lambda ab: tracked(ab[0].features, ab[1].features), jobs)):
            if found is not None:
                a.matches.append((b, *found))
    for frames in groups:
        for f in frames:
            if f.features is not None:
                f.features.grey = None


# The four terms fitted in a band: what to add to k1's and k2's correction (px at the half-diagonal) at the
# band's median zoom, and how each changes across the band, linearly in the law's variable. What is off may
# change within a band as fast as the lens does (a copy's k1 off by a fifth where k1 changes by a third), and
# terms held over the band would be fitted to a change they cannot follow. Two more, shared by every band
# of a flight: how far the distortion centre moved (px); held at zero unless the flight determines them.
TERMS = 6


def added(model, t, radius, u=0.0):
    """``model`` with ``t[0] + u t[2]`` px (at ``radius``) added to its k1's correction, ``t[1] + u t[3]``
    to its k2's (``u``: where the frame lies in its band, :meth:`ViewFit.u`) and its centre moved by
    ``t[4:6]`` where given."""
    dc = t[4:6] if len(t) > 4 else (0.0, 0.0)
    return DivisionModel(model.k1 + (t[0] + u * t[2]) / radius ** 3, model.xc + dc[0], model.yc + dc[1],
                         model.k2 + (t[1] + u * t[3]) / radius ** 5)


@dataclass
class ViewFit:
    """What the views of a band measured."""

    pairs: int = 0
    t_px: tuple = ()              # the six terms (px of correction at the half-diagonal; the centre's move)
    x_median: float = math.nan    # the band's median law variable, where the terms' u is 0 ...
    x_range: tuple = (math.nan, math.nan)   # ... and its frames' least and greatest: u changes by 1 over it
    residual_px: float = math.nan
    residual_std_px: float = math.nan
    reason: str = ""

    def u(self, x):
        """Where the law variable ``x`` lies in the band: its distance from the median over the band's span."""
        return (x - self.x_median) / max(self.x_range[1] - self.x_range[0], 1e-12)


def corrected_at(fit, model_at, shape, x):
    """The calibration's model at ``x`` (``model_at(x)``, frames of ``shape``) with the terms ``fit``
    (a :class:`ViewFit`) measured added: what the views say the lens is there."""
    h, w = shape
    return added(model_at(x), fit.t_px, math.hypot(w / 2, h / 2), fit.u(x))


def _undistorted(p, model, radius, u):
    """Points ``p`` corrected by ``model`` (the calibration's with a band's terms added) and their
    derivatives in the six terms (N, 2, 6): the division model written out, as
    ``DivisionModel.undistort_points`` has it."""
    d = p - model.centre
    r2 = np.sum(d * d, axis=1)
    den = model.denominator(r2)
    g1 = -d * (r2 / (den * den))[:, None] / radius ** 3
    g2 = -d * (r2 * r2 / (den * den))[:, None] / radius ** 5
    # the centre: d/dc (c + d / D) with d = p - c, dD/dc = -2 (k1 + 2 k2 r^2) d
    gc = (1 - 1 / den)[:, None, None] * np.eye(2) \
        + (2 * (model.k1 + 2 * model.k2 * r2) / (den * den))[:, None, None] * d[:, :, None] * d[:, None, :]
    return model.centre + d / den[:, None], np.concatenate([np.stack([g1, g2, u * g1, u * g2], axis=2), gc], axis=2)


class _Pair:
    """A tracked pair in the fit: its points, the frames' models and places in the band, its homography."""

    def __init__(self, pa, pb, a, b, i, j, hom):
        self.pa, self.pb, self.a, self.b, self.i, self.j, self.hom = pa, pb, a, b, i, j, hom

    def linearised(self, t, radius):
        """Transfer residuals (2N,) under the six terms ``t`` and this homography, their derivatives in t
        (2N, 6) and in the homography's first eight entries (2N, 8)."""
        (ma, ua), (mb, ub) = self.a, self.b
        a, ga = _undistorted(self.pa, added(ma, t, radius, ua), radius, ua)
        b, gb = _undistorted(self.pb, added(mb, t, radius, ub), radius, ub)
        x = np.column_stack([a, np.ones(len(a))])
        wv = x @ self.hom.T
        z = wv[:, 2]
        proj = wv[:, :2] / z[:, None]
        # d proj / d w: [[1/z, 0, -x/z], [0, 1/z, -y/z]]
        jp = np.zeros((len(a), 2, 3))
        jp[:, 0, 0] = jp[:, 1, 1] = 1 / z
        jp[:, :, 2] = -proj / z[:, None]
        jt = (jp @ self.hom[:, :2]) @ ga - gb
        jh = (jp[:, :, :, None] * x[:, None, None, :]).reshape(len(a), 2, 9)[:, :, :8]
        return (proj - b).ravel(), jt.reshape(-1, TERMS), jh.reshape(-1, 8)


def _normal(pairs, t, radius, scale=None):
    """Per pair, its share of the Gauss-Newton normal equations in t once its homography is eliminated
    (variable projection), Huber-weighted at the residuals' robust ``scale`` (found here where None):
    (A, g, residuals, Q, R, weighted jt, weighted r); and the scale."""
    lin = [p.linearised(t, radius) for p in pairs]
    if scale is None:
        scale = 1.4826 * float(np.median(np.abs(np.concatenate([r for r, _, _ in lin])))) + 1e-9
    out = []
    for r, jt, jh in lin:
        sw = np.sqrt(np.minimum(1.0, HUBER * scale / np.maximum(np.abs(r), 1e-12)))
        rw, jtw, jhw = r * sw, jt * sw[:, None], jh * sw[:, None]
        q, rr = np.linalg.qr(jhw)
        rp, jp = rw - q @ (q.T @ rw), jtw - q @ (q.T @ jtw)
        out.append((jp.T @ jp, jp.T @ rp, r, q, rr, jtw, rw))
    return out, scale


def _steps(bands, keep=None, centre=False):
    """One Gauss-Newton step of each band's terms from its pairs' ``shares`` (``bands``: one list per band;
    ``keep``: which of them count, all where None): each band's four own terms, and with ``centre`` the
    two it shares with every other band (their own equations eliminated first, Schur's complement)."""
    blocks = []
    for k, shares in enumerate(bands):
        sel = [s for j, s in enumerate(shares) if keep is None or keep[k][j]]
        a, g = sum((s[0] for s in sel), np.zeros((TERMS, TERMS))), sum((s[1] for s in sel), np.zeros(TERMS))
        blocks.append((a[:4, :4] + 1e-9 * np.trace(a[:4, :4]) * np.eye(4), a[:4, 4:], a[4:, 4:], g))
    dc = np.zeros(2)
    if centre:
        schur, rhs = np.zeros((2, 2)), np.zeros(2)
        for att, atc, acc, g in blocks:
            x = np.linalg.solve(att, np.column_stack([atc, g[:4]]))
            schur += acc - atc.T @ x[:, :2]
            rhs += g[4:] - atc.T @ x[:, 2]
        dc = -np.linalg.solve(schur + 1e-9 * np.trace(schur) * np.eye(2), rhs)
    return [np.append(-np.linalg.solve(att, g[:4] + atc @ dc), dc) for att, atc, _, g in blocks]


def _moved(pairs, shares, dt):
    """Each pair's homography moved by its part of the step ``dt``."""
    for p, (_, _, _, q, rr, jtw, rw) in zip(pairs, shares):
        dh = -np.linalg.lstsq(rr, q.T @ (rw + jtw @ dt), rcond=None)[0]
        p.hom = p.hom + np.append(dh, 0.0).reshape(3, 3)


def _iterate(bands, ts, radius, iterations, centre=False, shares=None):
    """Gauss-Newton from the terms ``ts`` of ``bands`` (each a list of pairs, whose homographies move with
    the terms): each band's own four, and with ``centre`` the move they share; ``shares``: the pairs'
    shares at ``ts`` where known. The terms after ``iterations`` steps."""
    ts = list(ts)
    for it in range(iterations):
        if it or shares is None:
            shares = [_normal(pairs, t, radius)[0] for pairs, t in zip(bands, ts)]
        for k, (pairs, sh, dt) in enumerate(zip(bands, shares, _steps(shares, centre=centre))):
            _moved(pairs, sh, dt)
            ts[k] = ts[k] + dt
    return ts


def _start(tracks, t, radius, threshold):
    """The tracked pairs whose homography (RANSAC, ``threshold`` px) under ``t`` keeps MIN_PAIR_MATCHES of
    their points, as :class:`_Pair`."""
    import cv2

    out = []
    for pa, pb, (ma, ua), (mb, ub), i, j in tracks:
        hom, mask = cv2.findHomography(added(ma, t, radius, ua).undistort_points(pa),
                                       added(mb, t, radius, ub).undistort_points(pb), cv2.RANSAC, threshold)
        if hom is None:
            continue
        keep = mask.ravel().astype(bool)
        if keep.sum() >= MIN_PAIR_MATCHES:
            out.append(_Pair(pa[keep], pb[keep], (ma, ua), (mb, ub), i, j, hom / hom[2, 2]))
    return out


def _tightened(pairs, t, radius, threshold):
    """The pairs with only their points within ``threshold`` px of their homography under ``t``; those left
    with under MIN_PAIR_MATCHES dropped."""
    out = []
    for p in pairs:
        r = p.linearised(t, radius)[0].reshape(-1, 2)
        keep = np.hypot(r[:, 0], r[:, 1]) <= threshold
        if keep.sum() >= MIN_PAIR_MATCHES:
            out.append(_Pair(p.pa[keep], p.pb[keep], p.a, p.b, p.i, p.j, p.hom))
    return out


@dataclass
class CentreFit:
    """How far a flight's views say the distortion centre moved, in px of the check's frames; ``moved``
    where the flight determines it (:data:`CENTRE_T2`), else the centre was held."""

    px: tuple = (0.0, 0.0)
    std_px: tuple = (math.nan, math.nan)
    t2: float = math.nan
    effect_px: float = math.nan   # the most the move alone changes a band's correction (px over the frame)
    moved: bool = False

    @property
    def measured(self):
        """Whether the views measured it at all (a flight with viewed bands and the centre sought)."""
        return math.isfinite(self.t2)

    def to_dict(self):
        return {"moved": self.moved, "px": [round(float(v), 3) for v in self.px],
                "std_px": [round(float(v), 3) for v in self.std_px], "t2": round(float(self.t2), 2),
                "effect_px": round(float(self.effect_px), 4)}


#: The centre's move is jackknifed over this many groups of frames, and counts as moved where it lies
#: this far from none in its jackknife covariance (Hotelling's T^2, two dimensions: a centre that did not
#: move lies beyond 19.5 once in a hundred flights where the groups are independent; they are not quite).
CENTRE_GROUPS, CENTRE_T2 = 10, 30.0
#: ... and where the move alone changes some band's correction by this much (px over the frame): a
#: smaller one is not worth the two terms, whatever its T^2.
CENTRE_MIN_PX = 0.1
#: Gauss-Newton iterations of the centre's move with every band's terms.
CENTRE_ITERATIONS = 2


def _band(frames, model_at, radius):
    """A band's tracked pairs fitted with its own four terms: (its :class:`ViewFit` so far, its pairs
    (:class:`_Pair`), the six terms)."""
    where = {id(f): k for k, f in enumerate(frames)}
    xs = np.array([f.x for f in frames])
    fit = ViewFit(x_median=float(np.median(xs)), x_range=(float(xs.min()), float(xs.max())))

    def at(f):
        return model_at(f.x), fit.u(f.x)
    tracks = [(pa, pb, at(f), at(g), where[id(f)], where[id(g)])
              for f in frames for g, pa, pb in (getattr(f, "matches", None) or []) if id(g) in where]
    t = np.zeros(TERMS)
    pairs = _start(tracks, t, radius, RANSAC_PX[0])
    for k, threshold in enumerate(RANSAC_PX):
        if k:
            pairs = _tightened(pairs, t, radius, threshold)
        if len(pairs) < MIN_PAIRS:
            break
        t, = _iterate([pairs], [t], radius, ITERATIONS)
    fit.pairs = len(pairs)
    if len(pairs) < MIN_PAIRS:
        fit.reason = f"{len(pairs)} frame pairs tracked (need {MIN_PAIRS})"
    return fit, pairs, t


def _groups(bands, count):
    """For each of ``count`` jackknife groups, which of each band's pairs it keeps: those of neither frame
    in the group (every count-th frame of the band)."""
    return [[[p.i % count != g and p.j % count != g for p in pairs] for _, pairs, _ in bands] for g in range(count)]


def flight_views(groups, model_at, shape, centre=True):
    """:class:`ViewFit` of each band's frames (``groups``: lists of frames, each with ``x`` and the
    ``matches`` :func:`track_pairs` found), and the :class:`CentreFit` of them all; ``model_at(x)`` the
    calibration's model of a frame at the law variable x. A band's residual is the correction difference
    its fitted terms make at its median (px over the frame, as
    :func:`~zoomcorr.calib.metrics.model_difference`), its uncertainty a jackknife over its frames.

    Each band's four terms are fitted first; then, with ``centre``, the centre's move with them all
    together, kept where the flight determines it (:data:`CENTRE_T2`): a moved centre displaces
    points mostly as a homography does, and one band seldom tells it from one, but every band's frames
    are displaced by the same move."""
    h, w = shape
    radius = math.hypot(w / 2, h / 2)
    bands = [_band(frames, model_at, radius) for frames in groups]
    live = [b for b in bands if not b[0].reason]
    moved = CentreFit()
    if not live:
        return [b[0] for b in bands], moved
    ts = [t for _, _, t in live]
    shares = [_normal(pairs, t, radius)[0] for _, pairs, t in live]
    keeps = _groups(live, JACKKNIFE_GROUPS)
    if centre:
        joint_bands, joint = _joint(live, ts, shares, radius)
        shares_c = [_normal(pairs, t, radius)[0] for (_, pairs, _), t in zip(joint_bands, joint)]
        vals = [joint[0][4:] + _steps(shares_c, keep, centre=True)[0][4:]
                for keep in _groups(joint_bands, CENTRE_GROUPS)]
        dc, cov = joint[0][4:], jackknife_cov(vals)
        t2 = float(dc @ np.linalg.solve(cov + 1e-12 * np.eye(2), dc))
        effect = max(model_difference(added(model_at(fit.x_median), t, radius),
                                      added(model_at(fit.x_median), t[:4], radius), w, h)
                     for (fit, _, _), t in zip(joint_bands, joint))
        moved = CentreFit(tuple(float(v) for v in dc), tuple(float(v) for v in np.sqrt(np.diag(cov))), t2,
                          effect, t2 >= CENTRE_T2 and effect >= CENTRE_MIN_PX)
        if moved.moved:                        # else each band as its own terms left it
            live, ts, shares = joint_bands, joint, shares_c
    groups_steps = [_steps(shares, keep, centre=moved.moved) for keep in keeps]
    for k, ((fit, pairs, _), t) in enumerate(zip(live, ts)):
        base = model_at(fit.x_median)
        fit.t_px = tuple(float(v) for v in t)
        fit.residual_px = model_difference(added(base, t, radius), base, w, h)
        # each signed by the side of the whole band's terms it lies on
        vals = [math.copysign(model_difference(added(base, t + steps[k], radius), base, w, h), (t + steps[k]) @ t)
                for keep, steps in zip(keeps, groups_steps) if sum(keep[k]) >= MIN_PAIRS // 2]
        fit.residual_std_px = jackknife_std(vals) if len(vals) >= 2 else math.inf
    return [b[0] for b in bands], moved


def _joint(bands, ts, shares, radius):
    """``bands`` ((fit, pairs, terms)) after CENTRE_ITERATIONS steps of :func:`_iterate` with the centre
    from the terms ``ts`` (``shares``: the pairs' shares there): the bands with copies of their pairs (the
    bands' own homographies are kept for the centre held), and the terms."""
    bands = [(fit, [_Pair(p.pa, p.pb, p.a, p.b, p.i, p.j, p.hom) for p in pairs], t) for fit, pairs, t in bands]
    return bands, _iterate([pairs for _, pairs, _ in bands], ts, radius, CENTRE_ITERATIONS, True, shares)


def jackknife_cov(values):
    """The jackknife's covariance of an estimate from its ``values`` with each group left out (one row a
    group)."""
    v = np.asarray(values, dtype=np.float64)
    d = v - v.mean(axis=0)
    return (len(v) - 1) / len(v) * (d.T @ d)


def jackknife_std(values):
    """The jackknife's standard deviation of a scalar estimate from its ``values``, as :func:`jackknife_cov`."""
    return float(np.sqrt(jackknife_cov(values)))
