"""zoomcorr's own cache folder: the tuner's choices and the Vulkan adapter probe.

``ZOOMCORR_CACHE_DIR`` if set, else the user's cache folder as
``platformdirs`` says (``~/.cache/zoomcorr`` on Linux). Files there are
written as every zoomcorr output is (a temporary file, then a rename, the umask's mode);
a file that cannot be read or written costs only its saving, never a run.
"""

from __future__ import annotations

import json
import os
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
    """Write ``doc`` to ``path`` atomically (:func:`zoomcorr.host.imageio.atomic_output`); on failure one
    warning, and nothing else changes."""
    from .imageio import atomic_output

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path) as tmp:
            tmp.write_text(json.dumps(doc, indent=1))
        return True
    except OSError as exc:
        warnings.warn(f"could not write the cache file {path} ({exc.strerror or exc}); "
                      "set ZOOMCORR_CACHE_DIR to a writable folder", RuntimeWarning, stacklevel=3)
        return False
