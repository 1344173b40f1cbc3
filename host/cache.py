"""zoomcorr's own cache folder: the tuner's choices and the Vulkan adapter probe.

``ZOOMCORR_CACHE_DIR`` if set, else the user's cache folder as
``platformdirs`` says (``~/.cache/zoomcorr`` on Linux). Files there are
written atomically (a temporary file, then a rename) with the umask's mode;
a file that cannot be read or written costs only its saving, never a run.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import warnings
from pathlib import Path


def cache_dir():
    """The folder: ``ZOOMCORR_CACHE_DIR``, else the user's cache folder."""
    given = os.environ.get("ZOOMCORR_CACHE_DIR")
    if given:
        return Path(given)
    try:
        import platformdirs
        return Path(platformdirs.user_cache_dir("zoomcorr", False))
    except ImportError:  # pragma: no cover - a pyopencl dependency
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "zoomcorr"


def write_json(path, doc):
    """Write ``doc`` to ``path`` atomically; on failure one warning, and nothing else changes."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".part", dir=path.parent)
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh, indent=1)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
        return True
    except OSError as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        warnings.warn(f"could not write the cache file {path} ({exc.strerror or exc}); "
                      "set ZOOMCORR_CACHE_DIR to a writable folder", RuntimeWarning, stacklevel=3)
        return False
