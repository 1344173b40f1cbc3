"""The Vulkan backend of the corrector: wgpu (wgpu-native) running ``kernels/undistort.wgsl``.

Runs on Vulkan, Metal or D3D12 through wgpu; here on Mesa's lavapipe (the CPU
Vulkan driver, Debian's mesa-vulkan-drivers). :class:`VulkanPlan` is the
backend's half of :class:`~zoomcorr.host.corrector.Corrector`: built for one
frame layout, it uploads a frame, runs the kernel with the frame's parameters
and brings the result back. The geometry, the model and every check stay in the
Corrector, shared with the OpenCL backend.

Supports uint8 (gray, BGR, BGRA, packed four to a 32-bit word), uint16 (two to
a word) and float32 frames; frames stay on the host between calls (no device
arrays). wgpu is an optional dependency (``pip install wgpu``).
"""

from __future__ import annotations

import os
import tempfile
from importlib import resources

import numpy as np

from .cache import cache_dir, write_json
from .errors import DeviceError, InputError
from .model import RADIAL_N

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
            code = "import json; from zoomcorr.host.vulkan import adapters; print(json.dumps(adapters()))"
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
    files += sorted(glob.glob("/dev/dri/*")) + sorted(glob.glob("/dev/nvidia*"))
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


def _source(channels, kind):
    text = resources.files("zoomcorr.kernels").joinpath("undistort.wgsl").read_text()
    return f"const CN: u32 = {channels}u;\nconst KIND: u32 = {kind}u;\nconst RADIAL_N: u32 = {RADIAL_N}u;\n" + text


def _words(nbytes):
    return max(4, (int(nbytes) + 3) // 4 * 4)


class VulkanPlan:
    """The kernel built for frames of ``height x width x channels`` of ``dtype``, with its buffers."""

    GROUPS_X = 65535

    def __init__(self, height, width, channels, dtype):
        wgpu = _wgpu()
        self.dtype = np.dtype(dtype)
        if self.dtype not in KINDS:
            raise InputError(f"the Vulkan backend takes uint8, uint16 or float32 frames, got {self.dtype}")
        self.height, self.width, self.channels = height, width, channels
        self.device = device()
        module = self.device.create_shader_module(code=_source(channels, KINDS[self.dtype]))
        self.pipeline = self.device.create_compute_pipeline(layout="auto",
                                                            compute={"module": module, "entry_point": "undistort"})
        usage = wgpu.BufferUsage
        self._usage = usage
        nbytes = height * width * channels * self.dtype.itemsize
        self.src = self.device.create_buffer(size=_words(nbytes), usage=usage.STORAGE | usage.COPY_DST)
        self.table = self.device.create_buffer(size=4 * RADIAL_N, usage=usage.STORAGE | usage.COPY_DST)
        self.params = self.device.create_buffer(size=96, usage=usage.UNIFORM | usage.COPY_DST)   # struct Params
        self._dst = (None, None, None)          # size, buffer, bind group

    def _output(self, nbytes):
        if self._dst[0] != nbytes:
            u = self._usage
            buf = self.device.create_buffer(size=_words(nbytes), usage=u.STORAGE | u.COPY_SRC)
            group = self.device.create_bind_group(layout=self.pipeline.get_bind_group_layout(0), entries=[
                {"binding": 0, "resource": {"buffer": self.src}},
                {"binding": 1, "resource": {"buffer": buf}},
                {"binding": 2, "resource": {"buffer": self.table}},
                {"binding": 3, "resource": {"buffer": self.params}}])
            self._dst = (nbytes, buf, group)
        return self._dst[1], self._dst[2]

    def correct(self, frame, out, geometry, params, table, fill4):
        """Undistort ``frame`` into ``out`` (host arrays) with one frame's parameters.

        ``params`` are the kernel scalars in the order of FRAME_PARAMS
        (k1, k2, ru2_scale, xc, yc, x0, y0, sx, sy), ``table`` the radial
        table or None (k2 = 0), ``fill4`` the fill of up to 4 channels.
        """
        q = self.device.queue
        data = np.ascontiguousarray(frame).view(np.uint8).reshape(-1)
        if data.size % 4:
            data = np.concatenate([data, np.zeros(4 - data.size % 4, np.uint8)])
        q.write_buffer(self.src, 0, data)
        if table is not None:
            q.write_buffer(self.table, 0, np.ascontiguousarray(table, np.float32))
        n_values = out.size
        per_word = 4 // self.dtype.itemsize
        words = -(-n_values // per_word)
        groups = -(-words // 64)
        gx, gy = min(groups, self.GROUPS_X), -(-groups // self.GROUPS_X)
        header = np.array([self.width, self.height, geometry.width, geometry.height, n_values, gx, 0, 0], np.uint32)
        floats = np.zeros(16, np.float32)
        floats[:9] = params
        floats[12:16] = fill4
        q.write_buffer(self.params, 0, header.tobytes() + floats.tobytes())
        dst, group = self._output(out.nbytes)
        encoder = self.device.create_command_encoder()
        pass_ = encoder.begin_compute_pass()
        pass_.set_pipeline(self.pipeline)
        pass_.set_bind_group(0, group)
        pass_.dispatch_workgroups(gx, gy, 1)
        pass_.end()
        q.submit([encoder.finish()])
        raw = q.read_buffer(dst, 0, _words(out.nbytes))
        out.reshape(-1).view(np.uint8)[:] = np.frombuffer(raw, np.uint8, count=out.nbytes)
        return out
