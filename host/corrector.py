"""The frame corrector: a plan built once and reused for every frame."""

from __future__ import annotations

import os
import threading

import numpy as np

from .device import build_program, default_context
from .errors import InputError
from .geometry import Geometry, resolve_geometry
from .kernelconfig import FRAME_PARAMS, KernelConfig
from .model import RADIAL_N, DivisionModel
from .pixels import describe, fill_values, frame_layout


#: The ISA macros the kernels report (``ZC_ISA_BITS`` of ``kernels/frame.h``), bit by bit.
ISA_BITS = ("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vbmi", "neon")


def gathers_in_use(context=None):
    """Whether uint8 correctors on ``context``'s device read with vector gathers (AVX2 or AVX-512).

    Asked of the corrector's own program (:meth:`Corrector.build_info`), so
    it is the kernel's preprocessor test that answers.
    """
    if context is None:
        context, _ = default_context()
    return Corrector((16, 16), np.uint8, context=context).build_info()["gathers"]


BACKENDS = ("opencl", "vulkan", "auto")


def choose_backend(backend=None, context=None):
    """The backend a Corrector runs on: ``backend``, else ``ZOOMCORR_BACKEND``, else "auto".

    "auto": OpenCL when a context is given or its chosen device is a GPU;
    else Vulkan when wgpu sees a GPU adapter; else OpenCL on the CPU.
    """
    backend = backend or os.environ.get("ZOOMCORR_BACKEND") or "auto"
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend != "auto":
        if backend == "vulkan" and context is not None:
            raise InputError("an OpenCL context was given with backend='vulkan'; use one or the other")
        return backend
    if context is not None:
        return "opencl"
    import pyopencl as cl

    from .device import choose_device

    try:
        if choose_device().type & cl.device_type.GPU:
            return "opencl"
    except Exception:  # noqa: BLE001, S110 - no OpenCL at all: see whether Vulkan has a GPU
        pass
    from .vulkan import probe_adapters

    if any(a["type"] in ("DiscreteGPU", "IntegratedGPU") for a in probe_adapters()):
        return "vulkan"
    return "opencl"


def _round_up(n, m):
    return (n + m - 1) // m * m


class Corrector:
    """Undistort frames of one shape and dtype on an OpenCL device.

    A plan: the program is built, the kernels made and the device buffers
    allocated once; every call then only copies the frame, sets the frame's
    parameters as kernel arguments and launches. The parameters may change on
    every frame.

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
        Where to run; by default the device :func:`~zoomcorr.host.device.choose_device`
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
    backend : {"opencl", "vulkan", "auto"}, optional
        Where the kernel runs: OpenCL (``kernels/undistort*.cl``) or Vulkan
        through wgpu (``kernels/undistort.wgsl``, :mod:`zoomcorr.host.vulkan`);
        "auto" (default, or ``ZOOMCORR_BACKEND``): a GPU through whichever API
        has one, else OpenCL on the CPU. ``corr.backend`` says which runs.
        Everything but the launch is shared: geometry, model, checks.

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
        if self.backend == "vulkan":
            from .vulkan import VulkanPlan

            self._vulkan = VulkanPlan(self.height, self.width, self.channels, self.dtype)
            self.context = self.queue = self.config = None
            return
        self._init_opencl(context, queue, config, tune)

    def _init_opencl(self, context, queue, config, tune):
        import pyopencl as cl

        if context is None:
            context, default_queue = default_context()
            queue = queue or default_queue
        self.context = context
        self.queue = queue or cl.CommandQueue(context)
        if tune and config is None:
            from .tuner import ensure_tuned

            ensure_tuned(self.dtype, self.channels, self.context, self.queue)
        self.config = config or KernelConfig.for_device(self.queue.device, self.dtype, channels=self.channels)
        if not isinstance(self.config, KernelConfig):
            raise InputError(f"config must be a KernelConfig, got {type(self.config).__name__}")
        self._build_info = None
        self.program = build_program(context, self.config.source, self.config.defines(self.dtype, self.channels))
        # Kernel objects are kept: each `program.name` lookup makes a new one.
        image_args = [None, np.int32, np.int32, np.int32, None, np.int32, np.int32, np.int32]
        self._k_frame = cl.Kernel(self.program, "undistort")
        self._k_frame.set_scalar_arg_dtypes(image_args + [None] + [np.float32] * len(FRAME_PARAMS) + [None])
        self._k_batch = cl.Kernel(self.program, "undistort_batch")
        self._k_batch.set_scalar_arg_dtypes(image_args + [np.int32, np.int32, None, None, None])
        # the radial table of a k2 = 0 frame is never read
        self._no_table = cl.Buffer(context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                                   hostbuf=np.zeros(RADIAL_N, np.float32))
        self._frame_elems = self.height * self.width * self.channels
        self._buffers = {}
        # CPU devices (PoCL) share the host's memory: frames are used in place there
        dev = self.queue.device
        self._host_memory = bool(dev.type & cl.device_type.CPU) and os.environ.get("ZOOMCORR_ZERO_COPY", "1") != "0"

    # -- helpers -----------------------------------------------------------
    def _buffer(self, key, nbytes, flags):
        """A device buffer of at least ``nbytes``, reused between calls."""
        import pyopencl as cl

        buf = self._buffers.get(key)
        if buf is None or buf.size < nbytes:
            buf = cl.Buffer(self.context, flags, max(int(nbytes), 1))
            self._buffers[key] = buf
        return buf

    def build_info(self):
        """How the plan's program was built, as its preprocessor saw it.

        Returns
        -------
        dict
            ``gathers`` (bool: vector gathers in use), ``run`` (pixels per
            run), ``runs`` (runs per work-item) and ``isa`` (the vector ISA
            macros the kernel compiler defined, e.g. ``["sse4.2", "avx",
            "avx2", "fma"]``).
        """
        import pyopencl as cl

        if self._build_info is None:
            res = np.zeros(4, np.int32)
            buf = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, res.nbytes)
            cl.Kernel(self.program, "build_info")(self.queue, (1,), None, buf)
            cl.enqueue_copy(self.queue, res, buf)
            isa = [name for bit, name in enumerate(ISA_BITS) if int(res[3]) >> bit & 1]
            self._build_info = {"gathers": bool(res[0]), "run": int(res[1]), "runs": int(res[2]), "isa": isa}
        return self._build_info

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
        if on_device and self.backend == "vulkan":
            raise InputError("the Vulkan backend takes NumPy frames; device arrays are pyopencl's (backend='opencl')")
        if not on_device and not isinstance(frames, np.ndarray):
            raise InputError(f"frame must be a NumPy or pyopencl array, got {type(frames).__name__}")
        if frames.dtype != self.dtype or tuple(frames.shape) != want:
            raise InputError(
                f"frame must be {self.dtype} {want} (the Corrector's plan), got {describe(frames)}")
        if not frames.flags.c_contiguous:
            raise InputError(
                f"frame must be C-contiguous, got a strided {describe(frames)} view; "
                "pass np.ascontiguousarray(frame)")
        if on_device and frames.context != self.context:
            raise InputError("device frame lives in another OpenCL context than the Corrector")
        return on_device

    def _output(self, out, shape, on_device):
        import pyopencl.array as cla

        if out is None:
            return cla.empty(self.queue, shape, self.dtype) if on_device else np.empty(shape, self.dtype)
        kind = cla.Array if on_device else np.ndarray
        if not isinstance(out, kind) or out.dtype != self.dtype or tuple(out.shape) != shape \
                or not out.flags.c_contiguous:
            where = "pyopencl" if on_device else "NumPy"
            raise InputError(f"out must be a C-contiguous {where} array {self.dtype} {shape}, got {describe(out)}")
        return out

    def _global_size(self, geometry, n=None):
        lx, ly = self.config.local_size
        # each work-item writes config.item_pixels consecutive pixels of a row
        g = (_round_up(-(-geometry.width // self.config.item_pixels), lx), _round_up(geometry.height, ly))
        return (g + (n,), (lx, ly, 1)) if n is not None else (g, (lx, ly))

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

    def _small_buffer(self, key, array):
        """A reused device buffer holding ``array`` (copied, blocking: it is small)."""
        import pyopencl as cl

        buf = self._buffer(key, array.nbytes, cl.mem_flags.READ_ONLY)
        cl.enqueue_copy(self.queue, buf, array, is_blocking=True)
        return buf

    def _launch(self, frames, result, on_device, geometry, scalars, n=None):
        """Run one launch, a frame (``n`` None) or a batch of ``n``, and bring the result back.

        ``scalars`` are the kernel's arguments after the images: for a frame
        the radial table buffer and the frame's parameters, for a batch the
        tables, the parameter rows and the fill. On CPU devices host arrays
        are used in place (zero copy); elsewhere they are copied to reused
        device buffers and back.
        """
        import pyopencl as cl

        mf = cl.mem_flags
        zero_copy = not on_device and self._host_memory
        if on_device:
            src, dst = frames.data, result.data
        elif zero_copy:
            src = cl.Buffer(self.context, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=frames)
            dst = cl.Buffer(self.context, mf.WRITE_ONLY | mf.USE_HOST_PTR, hostbuf=result)
        else:
            src = self._buffer("src", frames.nbytes, mf.READ_ONLY)
            cl.enqueue_copy(self.queue, src, frames, is_blocking=False)
            dst = self._buffer("dst", result.nbytes, mf.WRITE_ONLY)
        gsize, lsize = self._global_size(geometry, n)
        images = (src, self.width * self.channels, self.width, self.height,
                  dst, geometry.width * self.channels, geometry.width, geometry.height)
        if n is None:
            self._k_frame(self.queue, gsize, lsize, *images, *scalars)
        else:
            out_elems = geometry.width * geometry.height * self.channels
            self._k_batch(self.queue, gsize, lsize, *images, self._frame_elems, out_elems, *scalars)
        if zero_copy:
            # wait for the kernel; the map makes its writes visible in `result` (the rule for USE_HOST_PTR)
            mapped, _ = cl.enqueue_map_buffer(self.queue, dst, cl.map_flags.READ, 0, result.shape,
                                              result.dtype, is_blocking=True)
            del mapped
            src.release()
            dst.release()
        elif not on_device:
            cl.enqueue_copy(self.queue, result, dst, is_blocking=True)
        return result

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
            if self.backend == "vulkan":
                return self._vulkan.correct(frame, result, geometry, params, table, self._fill4)
            radial = self._no_table if table is None else self._small_buffer("radial", table)
            return self._launch(frame, result, on_device, geometry, [radial, *params, self._fill4])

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
        if self.backend == "vulkan":                 # frame by frame, one geometry for all
            with self._lock:
                result = self._output(out, shape, on_device)
                for i, m in enumerate(models):
                    params, table = self._frame_params(m, geometry)
                    self._vulkan.correct(frames[i], result[i], geometry, params, table, self._fill4)
            return result
        params = np.zeros((n, len(FRAME_PARAMS)), np.float32)
        tables = np.zeros((n, RADIAL_N), np.float32)
        for i, m in enumerate(models):
            row, table = self._frame_params(m, geometry)
            params[i] = row
            if table is not None:
                tables[i] = table
        with self._lock:
            result = self._output(out, shape, on_device)
            scalars = [self._small_buffer("tables", tables), self._small_buffer("params", params), self._fill4]
            return self._launch(frames, result, on_device, geometry, scalars, n)

    def device_name(self):
        """The device the kernel runs on."""
        if self.backend == "vulkan":
            from .vulkan import adapter_name
            return adapter_name()
        return self.queue.device.name.strip()

    def __repr__(self):
        return (f"Corrector(shape={self.shape}, dtype={self.dtype}, fit={self.fit!r}, backend={self.backend!r}, "
                f"device={self.device_name()!r})")
