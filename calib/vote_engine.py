"""Vote engines: the linearity votes (eqs. 11-12) of many candidates (k1, xc, yc) at once.

Two engines with one interface: :class:`OpenCLVoteEngine` runs a whole level of
the search in one launch of ``kernels/vote.cl``; :class:`NumpyVoteEngine` is its
twin, the same steps written plainly with NumPy (:mod:`zoomcorr.calib.hough`).
Each is a plan for one set of edge points: ``engine.votes(candidates)``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..host.device import build_program, default_context, device_kind
from ..host.errors import InputError
from ..host.model import DivisionModel
from .hough import (
    KERNEL_CONSTANTS,
    MAX_BETA,
    TRUNCATED_HOT,
    TRUNCATED_PEAKS,
    HoughFrame,
    edge_array,
    hough_bins,
    hough_lines,
    line_membership,
    line_votes,
    undistorted_edges,
)


class VoteEngine:
    """What both engines share: the points, the settings and the Hough frame.

    Parameters
    ----------
    edges : Edges
        The points the votes are counted over (the search's subsample).
    config : SearchConfig
    """

    def __init__(self, edges, config):
        if len(edges) == 0:
            raise InputError("no edge points to vote with")
        if not 1 <= config.n_beta <= MAX_BETA:
            raise InputError(f"n_beta must be 1..{MAX_BETA} (the kernel's beta tables), got {config.n_beta}")
        self.edges, self.config = edges, config
        h, w = edges.shape
        self.shape = (h, w)
        self.frame = HoughFrame.for_image(w, h, config.rho_step)
        #: candidates whose Hough transform overflowed a capacity of the kernel (hot bins, peaks)
        self.truncated = 0

    def votes(self, candidates, with_lines=False):
        """Votes of each candidate (C, 3) of (k1, xc, yc); with each one's (beta, rho) lines if asked."""
        raise NotImplementedError


class NumpyVoteEngine(VoteEngine):
    """The kernel's twin: every candidate's Hough transform and votes in NumPy, one after another."""

    def __init__(self, edges, config, context=None, queue=None):
        super().__init__(edges, config)
        self._pts = edge_array(edges).astype(np.float64)

    def votes(self, candidates, with_lines=False):
        out, lines = [], []
        for k1, xc, yc in np.asarray(candidates, dtype=np.float64):
            x, y, beta, valid, scale = undistorted_edges(self._pts, DivisionModel(k1, xc, yc), self.frame)
            bins = hough_bins(x, y, beta, valid, self.config, self.frame)
            ln, peaks = hough_lines(bins, self.config, self.frame)
            member = line_membership(bins, peaks, self.config, self.frame)
            out.append(float(line_votes(x, y, beta, member, ln, self.config, scale).sum()))
            lines.append(ln)
        votes = np.array(out)
        return (votes, lines) if with_lines else votes


class OpenCLVoteEngine(VoteEngine):
    """A level of candidates in one launch of ``kernels/vote.cl``.

    The program, the kernel and the scratch buffers are made once and reused
    for every level. A candidate whose Hough transform has more hot bins or
    local maxima than the kernel holds (``MAX_HOT``, ``MAX_PEAKS``) loses the
    excess: counted in ``truncated`` and warned about once.

    Parameters
    ----------
    edges : Edges
    config : SearchConfig
    context, queue : optional
        As for :class:`zoomcorr.Corrector`.
    """

    WG = 64
    #: points a work-item takes at a time (the kernel's float8 lanes); the points are padded to a multiple of it
    POINT_RUN = 8

    @classmethod
    def defines(cls, top_n, cpu):
        """The kernel's ``-D`` constants for ``top_n`` lines, on a CPU device or not."""
        return {"WG": cls.WG, "POINT_RUN": cls.POINT_RUN, "TOP_N": top_n,
                "SERIAL_HISTOGRAM": int(cpu), "ZC_PORTABLE": int(not cpu), **KERNEL_CONSTANTS}

    def __init__(self, edges, config, context=None, queue=None):
        import pyopencl as cl

        super().__init__(edges, config)
        if context is None:
            context, default_queue = default_context()
            queue = queue or default_queue
        self.context, self.queue = context, queue or cl.CommandQueue(context)
        pts = edge_array(edges)
        pad = -len(pts) % self.POINT_RUN
        pts = np.concatenate([pts, np.full((pad, 4), np.nan, pts.dtype)])   # NaN points vote nowhere
        self.n_pts = len(pts)
        cpu = device_kind(self.queue.device) == "cpu"
        self.program = build_program(context, "vote.cl", self.defines(config.top_n, cpu))
        self.kernel = cl.Kernel(self.program, "vote_candidates")
        self.kernel.set_scalar_arg_dtypes(
            [None, np.int32, None, np.int32, np.float32, np.float32, np.float32, np.int32, np.int32,
             np.int32, np.float32, np.float32] + [None] * 8)
        self.n_groups = max(8, 4 * self.queue.device.max_compute_units)
        mf = cl.mem_flags
        self._pts = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
        nbins = config.n_beta * self.frame.n_rho
        self._acc = cl.Buffer(context, mf.READ_WRITE, self.n_groups * nbins * 4)
        cl.enqueue_fill_buffer(self.queue, self._acc, np.int32(0), 0, self.n_groups * nbins * 4)
        self._upts = cl.Buffer(context, mf.READ_WRITE, self.n_groups * self.n_pts * 16)
        self._ubin = cl.Buffer(context, mf.READ_WRITE, self.n_groups * self.n_pts * 16)
        self._hot = cl.Buffer(context, mf.READ_WRITE, self.n_groups * KERNEL_CONSTANTS["MAX_HOT"] * 4)
        self._next = cl.Buffer(context, mf.READ_WRITE, 4)   # the kernel's candidate counter
        self._zero = np.zeros(1, np.int32)
        self._cap = 0

    def _outputs(self, n):
        import pyopencl as cl

        if n > self._cap:
            mf = cl.mem_flags
            self._cap = max(n, 512)
            self._cands = cl.Buffer(self.context, mf.READ_ONLY, self._cap * 16)
            self._votes = cl.Buffer(self.context, mf.WRITE_ONLY, self._cap * 4)
            self._nlines = cl.Buffer(self.context, mf.WRITE_ONLY, self._cap * 4)
            self._lines = cl.Buffer(self.context, mf.WRITE_ONLY, self._cap * self.config.top_n * 8)

    def votes(self, candidates, with_lines=False):
        import pyopencl as cl

        cands = np.zeros((len(candidates), 4), np.float32)
        cands[:, :3] = candidates
        n = len(cands)
        self._outputs(n)
        cl.enqueue_copy(self.queue, self._cands, cands)
        f, cfg = self.frame, self.config
        cl.enqueue_copy(self.queue, self._next, self._zero)
        self.kernel(self.queue, (min(self.n_groups, n) * self.WG,), (self.WG,),
                    self._pts, self.n_pts, self._cands, n,
                    f.ox, f.oy, f.rho_max, f.n_rho, cfg.n_beta, cfg.min_line_points,
                    math.radians(cfg.delta_a_deg), cfg.delta_d,
                    self._acc, self._upts, self._ubin, self._hot,
                    self._votes, self._nlines, self._lines, self._next)
        votes = np.empty(n, np.float32)
        nl = np.empty(n, np.int32)
        cl.enqueue_copy(self.queue, votes, self._votes)
        cl.enqueue_copy(self.queue, nl, self._nlines)
        over = int(np.count_nonzero(nl & (TRUNCATED_HOT | TRUNCATED_PEAKS)))
        if over:
            if not self.truncated:
                warnings.warn(f"{over} of {n} candidates had more hot Hough bins or peaks than the vote kernel "
                              f"holds (MAX_HOT={KERNEL_CONSTANTS['MAX_HOT']}, MAX_PEAKS={KERNEL_CONSTANTS['MAX_PEAKS']}); "
                              "their votes may be low: fewer edge points (SearchConfig.max_points) avoid it",
                              RuntimeWarning, stacklevel=2)
            self.truncated += over
        nl &= TRUNCATED_HOT - 1
        if not with_lines:
            return votes.astype(np.float64)
        lines = np.empty((n, cfg.top_n, 2), np.float32)
        cl.enqueue_copy(self.queue, lines, self._lines)
        return votes.astype(np.float64), [lines[i, :nl[i]].astype(np.float64) for i in range(n)]
