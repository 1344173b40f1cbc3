"""The frame corrector: a plan built once and reused for every frame."""

from __future__ import annotations

import threading

import numpy as np

from .backends import BACKENDS, choose_backend, make_backend  # noqa: F401 - BACKENDS, choose_backend re-exported
from .errors import InputError
from .geometry import Geometry, resolve_geometry
from .kernelconfig import FRAME_PARAMS
from .model import RADIAL_N, DivisionModel
from .pixels import describe, fill_values, frame_layout


def gathers_in_use(context=None):
    """Whether uint8 correctors on ``context``'s OpenCL device read with vector gathers (AVX2 or AVX-512).

    Asked of the corrector's own program (:meth:`Corrector.build_info`), so
    it is the kernel's preprocessor test that answers.
    """
    return Corrector((16, 16), np.uint8, context=context, backend="opencl").build_info()["gathers"]


class Corrector:
    """Undistort frames of one shape and dtype, on the backend chosen (OpenCL, Vulkan or the NumPy twin).

    A plan: the backend builds its kernel and buffers once; every call then
    only checks the frame, computes the frame's parameters and hands them to
    the backend. The parameters may change on every frame.

    Parameters
    ----------
    shape : tuple of int
        Frame shape ``(H, W)`` for gray or ``(H, W, C)`` with C = 1, 3 or 4
        (BGR / BGRA, as OpenCV).
    dtype : dtype-like
        uint8, uint16 or float32.
    fit : {"same", "full", "crop"} or Geometry
        Output geometry (see :mod:`zoomcorr.host.geometry`). A name is
        evaluated per call from that call's model, so with ``full`` or
        ``crop`` the output size can change with the zoom; pass a
        :class:`Geometry` (e.g. ``Geometry.full(models, W, H)`` over a whole
        zoom range) to pin it for a sequence.
    fill : float or sequence of float
        Value of output pixels with no source, for all channels or per channel.
    context, queue : pyopencl.Context, pyopencl.CommandQueue, optional
        Where to run (the queue in order, pyopencl's default: a launch follows the copies
        before it without waiting for them); by default the device :func:`~zoomcorr.host.device.choose_device`
        picks (a GPU if present, else PoCL; ``ZOOMCORR_DEVICE`` overrides).
    config : KernelConfig, optional
        How to build and launch the OpenCL kernel; by default
        ``KernelConfig.for_device(queue.device, dtype, channels=C)``: the shape
        the autotuner kept for this device, else the device's default.
    tune : bool
        Tune first if the autotuner has nothing kept for this device, pixel
        type and channel count (about 2 s, once per machine; see
        :mod:`zoomcorr.host.tuner`). For long jobs: the video, pipe,
        GStreamer and batch paths pass True.
    backend : {"opencl", "vulkan", "numpy", "auto"}, optional
        Where the kernel runs (:mod:`zoomcorr.host.backends`): OpenCL
        (``kernels/undistort*.cl``), Vulkan through wgpu
        (``kernels/undistort.wgsl``), or the NumPy twin (slow; for checks);
        "auto" (default, or ``ZOOMCORR_BACKEND``): a GPU through whichever API
        has one, else OpenCL on the CPU. ``corr.backend`` says which runs.
        Everything but the kernel is shared: geometry, model, checks.

    Notes
    -----
    Pixel (0, 0) is the centre of the top-left pixel; x right, y down.

    A Corrector may be shared between threads: calls are serialised by a
    lock. For frames in parallel, make one Corrector per thread (they may
    share a context; the built program is shared).

    Examples
    --------
    >>> corr = Corrector((576, 720, 3), np.uint8)                   # doctest: +SKIP
    >>> out = corr(frame, DivisionModel(-2.4e-7, 336.9, 316.5))      # doctest: +SKIP
    """

    def __init__(self, shape, dtype=np.uint8, fit="same", *, fill=0, context=None, queue=None, config=None,
                 backend=None, tune=False):
        self.height, self.width, self.channels, self.dtype = frame_layout(shape, dtype)
        if self.height * self.width * self.channels >= 2**31:
            raise InputError(f"frame {tuple(shape)} has {self.height * self.width * self.channels} values; "
                             "the kernel addresses a frame with 32-bit offsets, so at most 2**31 - 1")
        self.shape = tuple(int(s) for s in shape)
        if not (fit in ("same", "full", "crop") or isinstance(fit, Geometry)):
            raise InputError(f"fit must be 'same', 'full', 'crop' or a Geometry, got {fit!r}")
        self.fit = fit
        self.fill = fill_values(fill, self.channels, self.dtype)
        self._fill4 = np.zeros(4, np.float32)
        self._fill4[:self.channels] = self.fill
        self._table_cache = (None, None)
        self._lock = threading.Lock()
        self._same = Geometry.same(self.width, self.height)
        self.backend = choose_backend(backend, context)
        self._backend = make_backend(self.backend, self.height, self.width, self.channels, self.dtype,
                                     context=context, queue=queue, config=config, tune=tune)

    # -- what runs it ----------------------------------------------------------
    @property
    def context(self):
        """The OpenCL context (device arrays live there); None on the other backends."""
        return self._backend.context

    @property
    def queue(self):
        """The OpenCL queue; None on the other backends."""
        return self._backend.queue

    @property
    def config(self):
        """The OpenCL kernel's :class:`KernelConfig`; None on the other backends."""
        return self._backend.config

    @property
    def nodes(self):
        """Whether the kernel interpolates the inverse map of k2 frames between exact nodes 8
        columns apart (the CPU-tuned OpenCL kernel, within about 1/256 px of the exact map; see
        :data:`zoomcorr.host.model.NODE_TOLERANCE`): the twin's ``nodes`` argument that matches."""
        return self.config is not None and self.config.nodes

    def build_info(self):
        """What the backend built: ``backend``, ``device``, ``kernel`` (a line), and its own details.

        On OpenCL, as the program's preprocessor saw it: ``gathers`` (vector
        gathers in use), ``run``, ``runs`` and ``isa`` (the vector ISA macros
        the kernel compiler defined).
        """
        return self._backend.build_info()

    def describe(self):
        """One line: the backend, its device and its kernel."""
        return self._backend.describe()

    def device_name(self):
        """The device the kernel runs on."""
        return self._backend.device_name()

    def geometry(self, models):
        """The output :class:`Geometry` for one model or a batch of them."""
        if self.fit == "same":
            return self._same
        return resolve_geometry(self.fit, models, self.width, self.height)

    def output_shape(self, geometry):
        """Output array shape for ``geometry``: ``(H_out, W_out[, C])``."""
        return geometry.shape + self.shape[2:]

    def _check_model(self, model):
        if not isinstance(model, DivisionModel):
            raise InputError(f"model must be a DivisionModel, got {type(model).__name__}")
        return model.check_domain(self.width, self.height)

    def _check_frames(self, frames, lead=()):
        """Check a frame (or a stack, with ``lead`` leading dimensions) against the plan."""
        import pyopencl.array as cla

        want = tuple(lead) + self.shape
        on_device = isinstance(frames, cla.Array)
        if on_device and not self._backend.device_arrays:
            raise InputError(f"the {self.backend} backend takes NumPy frames; device arrays are pyopencl's "
                             "(backend='opencl')")
        if not on_device and not isinstance(frames, np.ndarray):
            raise InputError(f"frame must be a NumPy or pyopencl array, got {type(frames).__name__}")
        if frames.dtype != self.dtype or tuple(frames.shape) != want:
            raise InputError(
                f"frame must be {self.dtype} {want} (the Corrector's plan), got {describe(frames)}")
        if not frames.flags.c_contiguous:
            raise InputError(
                f"frame must be C-contiguous, got a strided {describe(frames)} view; "
                "pass np.ascontiguousarray(frame)")
        if on_device:
            self._backend.check_device_frame(frames)
        return on_device

    def _output(self, out, shape, on_device):
        import pyopencl.array as cla

        if out is None:
            return self._backend.empty(shape, self.dtype) if on_device else np.empty(shape, self.dtype)
        kind = cla.Array if on_device else np.ndarray
        if not isinstance(out, kind) or out.dtype != self.dtype or tuple(out.shape) != shape \
                or not out.flags.c_contiguous:
            where = "pyopencl" if on_device else "NumPy"
            raise InputError(f"out must be a C-contiguous {where} array {self.dtype} {shape}, got {describe(out)}")
        return out

    def radial_table(self, model):
        """``model.radial_table`` for this plan's frame size (the last one is kept)."""
        if self._table_cache[0] != model:
            self._table_cache = (model, model.radial_table(self.width, self.height))
        return self._table_cache[1]

    def _frame_params(self, model, geometry):
        """One frame's kernel scalars, in the order of FRAME_PARAMS, and its radial table (or None)."""
        table, scale = self.radial_table(model) if model.k2 != 0 else (None, 0.0)
        values = {"k1": model.k1, "k2": model.k2, "ru2_scale": scale, "xc": model.xc, "yc": model.yc,
                  "x0": geometry.x0, "y0": geometry.y0, "sx": geometry.sx, "sy": geometry.sy}
        return [values[name] for name in FRAME_PARAMS], table

    # -- correction ----------------------------------------------------------
    def __call__(self, frame, model, out=None):
        """Undistort one frame.

        Parameters
        ----------
        frame : ndarray or pyopencl.array.Array
            Shape and dtype of the plan, C-contiguous. A device array stays
            on the device: the result is then a device array too.
        model : DivisionModel
            This frame's parameters.
        out : ndarray or pyopencl.array.Array, optional
            Where to write the result (same kind as ``frame``).

        Returns
        -------
        ndarray or pyopencl.array.Array, shape ``(H_out, W_out[, C])``
        """
        on_device = self._check_frames(frame)
        model = self._check_model(model)
        geometry = self.geometry(model)
        shape = self.output_shape(geometry)
        with self._lock:
            result = self._output(out, shape, on_device)
            params, table = self._frame_params(model, geometry)
            return self._backend.frame(frame, result, on_device, geometry, params, table, self._fill4)

    def correct_batch(self, frames, models, out=None):
        """Undistort a stack of frames in one launch, each with its own parameters.

        Parameters
        ----------
        frames : ndarray or pyopencl.array.Array, shape (N, H, W[, C]), or a sequence of N frames
        models : sequence of N DivisionModel
        out : array, optional
            Where to write the result, shape (N, H_out, W_out[, C]).

        Returns
        -------
        ndarray or pyopencl.array.Array, shape (N, H_out, W_out[, C])
            One geometry serves the whole batch: with ``fit="full"`` the union
            of the frames' canvases, with ``"crop"`` the intersection.
        """
        models = list(models)
        n = len(models)
        if n == 0:
            raise InputError("correct_batch needs at least one frame and one model")
        if isinstance(frames, (list, tuple)):
            if len(frames) != n:
                raise InputError(f"correct_batch got {len(frames)} frames and {n} models; expected as many of each")
            if any(self._check_frames(f) for f in frames):
                raise InputError("a list of frames must hold NumPy arrays; pass device frames as one "
                                 "pyopencl array of shape (N, H, W[, C])")
            frames = np.stack(frames)
        on_device = self._check_frames(frames, lead=(n,))
        models = [self._check_model(m) for m in models]
        geometry = self.geometry(models)
        shape = (n,) + self.output_shape(geometry)
        params = np.zeros((n, len(FRAME_PARAMS)), np.float32)
        tables = np.zeros((n, RADIAL_N), np.float32)
        for i, m in enumerate(models):
            row, table = self._frame_params(m, geometry)
            params[i] = row
            if table is not None:
                tables[i] = table
        with self._lock:
            result = self._output(out, shape, on_device)
            return self._backend.batch(frames, result, on_device, geometry, params, tables, self._fill4)

    def __repr__(self):
        return (f"Corrector(shape={self.shape}, dtype={self.dtype}, fit={self.fit!r}, backend={self.backend!r}, "
                f"device={self.device_name()!r})")
