"""The Vulkan backend of the corrector: wgpu (wgpu-native) running ``kernels/undistort.wgsl``.

Runs on Vulkan, Metal or D3D12 through wgpu; here on Mesa's lavapipe (the CPU
Vulkan driver, Debian's mesa-vulkan-drivers). :class:`VulkanBackend` is built
for one frame layout: it uploads the frames, runs the kernel once per frame
with each frame's parameters, a whole batch in one submission, and brings the
results back. The kernel's parameter block (``struct Params``) is generated
from :data:`~zoomcorr.host.kernelconfig.FRAME_PARAMS`, as the OpenCL kernels'
``ZC_NPARAMS`` is, so that host and kernel cannot drift apart.

Supports uint8 (gray, BGR, BGRA, packed four to a 32-bit word), uint16 (two to
a word) and float32 frames; frames stay on the host between calls (no device
arrays). wgpu is an optional dependency (``pip install wgpu``).
"""

from __future__ import annotations

import os
import tempfile
from importlib import resources

import numpy as np

from ..cache import cache_dir, write_json
from ..errors import DeviceError, InputError
from ..kernelconfig import FRAME_PARAMS
from ..model import RADIAL_N
from . import Backend

KINDS = {np.dtype(np.uint8): 0, np.dtype(np.uint16): 1, np.dtype(np.float32): 2}
_DEVICE = {}


def _quiet_runtime_dir():
    """Mesa warns "XDG_RUNTIME_DIR is invalid" without a private 0700 one; give it one."""
    d = os.environ.get("XDG_RUNTIME_DIR")
    if d and os.path.isdir(d) and (os.stat(d).st_mode & 0o077) == 0 and os.access(d, os.W_OK):
        return
    path = os.path.join(tempfile.gettempdir(), f"zoomcorr-xdg-{os.getuid()}")
    os.makedirs(path, mode=0o700, exist_ok=True)
    os.chmod(path, 0o700)
    os.environ["XDG_RUNTIME_DIR"] = path


def _wgpu():
    try:
        import wgpu
    except ImportError:
        raise DeviceError("the Vulkan backend needs wgpu (pip install wgpu) and a Vulkan driver "
                          "(e.g. apt-get install mesa-vulkan-drivers)") from None
    return wgpu


def adapters():
    """Vulkan (or Metal, D3D12) adapters wgpu sees: a list of dicts (name, type, backend, driver)."""
    try:
        wgpu = _wgpu()
    except DeviceError:
        return []
    _quiet_runtime_dir()
    out = []
    try:
        found = wgpu.gpu.enumerate_adapters_sync()
    except Exception:  # noqa: BLE001 - no driver: no adapters
        return []
    for a in found:
        info = a.info
        out.append({"name": info.get("device", ""), "type": info.get("adapter_type", ""),
                    "backend": info.get("backend_type", ""), "driver": info.get("description", "")})
    return out


_PROBE = {}


def probe_adapters(timeout=60):
    """:func:`adapters`, asked of a child process (the answer is kept for this process).

    Enumerating Vulkan adapters loads the driver into the process; Mesa's
    lavapipe brings its own LLVM, and with PoCL's LLVM in the same process a
    run aborted here once (PoCL compiling in two threads). Processes that only
    need to know whether a Vulkan GPU exists (the "auto" backend choice) ask a
    child instead, and never load the driver themselves.
    """
    import importlib.util
    import json
    import subprocess
    import sys

    if "adapters" not in _PROBE:
        found = []
        fingerprint = _driver_fingerprint()
        kept = _read_probe(fingerprint)
        if kept is not None:
            _PROBE["adapters"] = kept
        elif importlib.util.find_spec("wgpu") is not None:
            code = "import json; from zoomcorr.host.backends.vulkan import adapters; print(json.dumps(adapters()))"
            try:
                r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                                   env=dict(os.environ, PYTHONSAFEPATH="1"), check=False)
                if r.returncode == 0 and r.stdout.strip():
                    found = json.loads(r.stdout.strip().splitlines()[-1])
            except (OSError, subprocess.TimeoutExpired, ValueError):
                found = []
            else:
                write_json(cache_dir() / PROBE_CACHE, {"fingerprint": fingerprint, "adapters": found})
        _PROBE.setdefault("adapters", found)
    return _PROBE["adapters"]


#: The probe's answer is kept (a child process costs about 0.7 s) until the drivers change.
PROBE_CACHE = "vulkan-adapters.json"
_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")
#: Device nodes a GPU's Vulkan driver opens on Linux: Mesa's and NVIDIA's, and WSL's GPU.
_GPU_NODES = ("/dev/dri/*", "/dev/nvidia*", "/dev/dxg")


def no_gpu_nodes():
    """True on Linux where no GPU device node exists: no Vulkan driver can offer a GPU there (only
    lavapipe on the CPU), so the "auto" backend needs no probe."""
    import glob
    import sys

    return sys.platform.startswith("linux") and not any(glob.glob(p) for p in _GPU_NODES)


def _driver_fingerprint():
    """What the answer depends on: wgpu's version, the Vulkan driver manifests and the GPU device nodes."""
    import importlib.metadata
    import glob

    try:
        version = importlib.metadata.version("wgpu")
    except importlib.metadata.PackageNotFoundError:
        version = None
    files = [f for d in _ICD_DIRS for f in sorted(glob.glob(os.path.join(d, "*.json")))]
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):
        files += [f for f in os.environ.get(var, "").split(os.pathsep) if f]
    files += [f for p in _GPU_NODES for f in sorted(glob.glob(p))]
    stamps = []
    for f in files:
        try:
            stamps.append([f, os.stat(f).st_mtime_ns])
        except OSError:
            stamps.append([f, None])
    return {"wgpu": version, "files": stamps, "env": {v: os.environ.get(v) for v in ("VK_ICD_FILENAMES",
                                                                                    "VK_DRIVER_FILES")}}


def _read_probe(fingerprint):
    import json

    try:
        doc = json.loads((cache_dir() / PROBE_CACHE).read_text())
        if doc.get("fingerprint") == fingerprint and isinstance(doc.get("adapters"), list):
            return doc["adapters"]
    except (OSError, ValueError, AttributeError):
        pass
    return None


def device():
    """The wgpu device (one per process), on the adapter wgpu prefers."""
    if "device" not in _DEVICE:
        wgpu = _wgpu()
        _quiet_runtime_dir()
        adapter = wgpu.gpu.request_adapter_sync(power_preference="high-performance")
        if adapter is None:
            raise DeviceError("no Vulkan adapter found (install a driver, e.g. apt-get install mesa-vulkan-drivers)")
        _DEVICE["adapter"] = adapter
        _DEVICE["device"] = adapter.request_device_sync()
    return _DEVICE["device"]


def adapter_name():
    device()
    info = _DEVICE["adapter"].info
    return f"{info.get('device', '?')} ({info.get('backend_type', '?')}, {info.get('adapter_type', '?')})"


#: The parameter block's integer header (u32), then FRAME_PARAMS as f32 padded to whole vec4s, then the fill.
HEADER = ("src_w", "src_h", "dst_w", "dst_h", "n_values", "groups_x", "pad0", "pad1")
_N_FLOATS = -(-len(FRAME_PARAMS) // 4) * 4
PARAMS_BYTES = 4 * len(HEADER) + 4 * _N_FLOATS + 16
#: Offsets of bindings within one buffer (WebGPU's largest offset alignment).
ALIGN = 256


def params_struct():
    """The WGSL ``struct Params`` of the kernel, from HEADER and FRAME_PARAMS."""
    floats = list(FRAME_PARAMS) + [f"pad_f{i}" for i in range(_N_FLOATS - len(FRAME_PARAMS))]
    return ("struct Params {\n    " + ", ".join(f"{n}: u32" for n in HEADER) + ",\n    "
            + ", ".join(f"{n}: f32" for n in floats) + ",\n    fill: vec4<f32>,\n}\n")


def pack_params(header, params, fill4):
    """One frame's parameter block as bytes, in the layout of :func:`params_struct`."""
    floats = np.zeros(_N_FLOATS + 4, np.float32)
    floats[:len(FRAME_PARAMS)] = params
    floats[_N_FLOATS:] = fill4
    return np.asarray(header, np.uint32).tobytes() + floats.tobytes()


def _source(channels, kind):
    text = resources.files("zoomcorr.kernels").joinpath("undistort.wgsl").read_text()
    return (f"const CN: u32 = {channels}u;\nconst KIND: u32 = {kind}u;\nconst RADIAL_N: u32 = {RADIAL_N}u;\n"
            + params_struct() + text)


def _aligned(nbytes):
    return max(ALIGN, -(-int(nbytes) // ALIGN) * ALIGN)


class VulkanBackend(Backend):
    """The kernel built for frames of ``height x width x channels`` of ``dtype``, with its buffers."""

    name = "vulkan"
    GROUPS_X = 65535

    def __init__(self, height, width, channels, dtype):
        super().__init__(height, width, channels, np.dtype(dtype))
        wgpu = _wgpu()
        if self.dtype not in KINDS:
            raise InputError(f"the Vulkan backend takes uint8, uint16 or float32 frames, got {self.dtype}")
        self.device = device()
        module = self.device.create_shader_module(code=_source(channels, KINDS[self.dtype]))
        self.pipeline = self.device.create_compute_pipeline(layout="auto",
                                                            compute={"module": module, "entry_point": "undistort"})
        self._usage = wgpu.BufferUsage
        self._src_bytes = height * width * channels * self.dtype.itemsize
        self._plans = {}                # (n, output bytes) -> buffers and bind groups

    def device_name(self):
        return adapter_name()

    def build_info(self):
        return {"backend": self.name, "device": self.device_name(),
                "kernel": "undistort.wgsl, one 32-bit output word per invocation, work-groups of 64"}

    def _buffers(self, n, dst_bytes):
        """Buffers for ``n`` frames, each frame's part at an aligned offset, and one bind group per frame."""
        if (n, dst_bytes) in self._plans:
            return self._plans[n, dst_bytes]
        u = self._usage
        src_step, dst_step, table_step, par_step = (_aligned(self._src_bytes), _aligned(dst_bytes),
                                                    _aligned(4 * RADIAL_N), _aligned(PARAMS_BYTES))
        src = self.device.create_buffer(size=n * src_step, usage=u.STORAGE | u.COPY_DST)
        dst = self.device.create_buffer(size=n * dst_step, usage=u.STORAGE | u.COPY_SRC)
        table = self.device.create_buffer(size=n * table_step, usage=u.STORAGE | u.COPY_DST)
        par = self.device.create_buffer(size=n * par_step, usage=u.UNIFORM | u.COPY_DST)
        layout = self.pipeline.get_bind_group_layout(0)

        def part(buf, step, size, i):
            return {"buffer": buf, "offset": i * step, "size": -(-size // 4) * 4}

        groups = [self.device.create_bind_group(layout=layout, entries=[
            {"binding": 0, "resource": part(src, src_step, self._src_bytes, i)},
            {"binding": 1, "resource": part(dst, dst_step, dst_bytes, i)},
            {"binding": 2, "resource": part(table, table_step, 4 * RADIAL_N, i)},
            {"binding": 3, "resource": part(par, par_step, PARAMS_BYTES, i)}]) for i in range(n)]
        plan = {"src": src, "dst": dst, "table": table, "par": par, "groups": groups,
                "steps": (src_step, dst_step, table_step, par_step)}
        if len(self._plans) >= 4:                     # a few layouts at a time (frames, one batch size, ...)
            self._plans.pop(next(iter(self._plans)))
        self._plans[n, dst_bytes] = plan
        return plan

    def frame(self, frame, result, on_device, geometry, params, table, fill4):
        tables = np.zeros((1, RADIAL_N), np.float32) if table is None else np.asarray(table, np.float32)[None]
        self.batch(frame[None], result[None], on_device, geometry, np.asarray([params], np.float32), tables, fill4)
        return result

    def batch(self, frames, result, on_device, geometry, params, tables, fill4):
        """Every frame's dispatch in one command buffer, one submission, one read back."""
        n = len(params)
        dst_bytes = result[0].nbytes
        plan = self._buffers(n, dst_bytes)
        src_step, dst_step, table_step, par_step = plan["steps"]
        q = self.device.queue
        staged = np.zeros((n, src_step), np.uint8)
        staged[:, :self._src_bytes] = np.ascontiguousarray(frames).view(np.uint8).reshape(n, -1)
        q.write_buffer(plan["src"], 0, staged)
        staged_tables = np.zeros((n, table_step // 4), np.float32)
        staged_tables[:, :RADIAL_N] = tables
        q.write_buffer(plan["table"], 0, staged_tables)
        n_values = result[0].size
        words = -(-n_values // (4 // self.dtype.itemsize))
        groups = -(-words // 64)
        gx, gy = min(groups, self.GROUPS_X), -(-groups // self.GROUPS_X)
        header = (self.width, self.height, geometry.width, geometry.height, n_values, gx, 0, 0)
        blocks = np.zeros((n, par_step), np.uint8)
        for i in range(n):
            blocks[i, :PARAMS_BYTES] = np.frombuffer(pack_params(header, params[i], fill4), np.uint8)
        q.write_buffer(plan["par"], 0, blocks)
        encoder = self.device.create_command_encoder()
        pass_ = encoder.begin_compute_pass()
        pass_.set_pipeline(self.pipeline)
        for group in plan["groups"]:
            pass_.set_bind_group(0, group)
            pass_.dispatch_workgroups(gx, gy, 1)
        pass_.end()
        q.submit([encoder.finish()])
        raw = np.frombuffer(q.read_buffer(plan["dst"], 0, n * dst_step), np.uint8).reshape(n, dst_step)
        result.reshape(n, -1).view(np.uint8)[:] = raw[:, :dst_bytes]
        return result
