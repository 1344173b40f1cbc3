"""Reading and writing images: clear errors, and nothing overwritten half-way.

Outputs are written to a temporary file in the destination folder and then
renamed over the final name, so an interrupted or failed write never leaves a
partial file under that name and never damages an existing one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def read_image(path):
    """Read an image as OpenCV does (BGR or BGRA, 8 or 16 bit, or gray), unchanged.

    Raises
    ------
    InputError
        If the file is missing or cannot be decoded.
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise InputError(f"image {str(p)!r} does not exist or is not a file")
    data = np.fromfile(p, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None or img.size == 0:
        raise InputError(f"image {str(p)!r} could not be decoded (unreadable, truncated, or not an image)")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    return img


#: The first bytes of the image formats read_image reads.
_IMAGE_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"II*\x00", b"MM\x00*", b"BM")


def is_image_file(path):
    """Whether ``path`` is a file that starts like a PNG, JPEG, TIFF or BMP (by content, not name)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return False
    return head.startswith(_IMAGE_MAGIC)


def check_output_path(path, *inputs, suffixes=IMAGE_SUFFIXES):
    """Check that ``path`` can be written and is none of ``inputs``; return it as a Path."""
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise InputError(f"output {str(p)!r} must end in one of {', '.join(suffixes)}")
    if not p.parent.resolve().is_dir():
        raise InputError(f"output folder {str(p.parent)!r} does not exist")
    for src in inputs:
        if Path(src).resolve() == p.resolve():
            raise InputError(f"output {str(p)!r} is the input; choose another name (the input is never overwritten)")
    return p


@contextlib.contextmanager
def atomic_output(path):
    """Yield a temporary path beside ``path`` with its suffix; rename it to ``path`` on success.

    On any error (or interruption) the temporary file is removed and
    ``path`` is left as it was.
    """
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=f".part{p.suffix}", dir=p.parent)
    os.close(fd)
    # mkstemp makes the file 0600; the output gets the mode a plain open() would give it
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield Path(tmp)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def output_file(path, *inputs, suffixes=IMAGE_SUFFIXES):
    """Check an output path (:func:`check_output_path`), then write it atomically (:func:`atomic_output`).

    The one way every zoomcorr writer makes a file: yields the temporary path
    to write; on success it is renamed to ``path`` with the umask's mode; on
    failure ``path`` is left as it was. ``suffixes=None`` accepts any name.
    """
    p = check_output_path(path, *inputs, suffixes=suffixes)
    with atomic_output(p) as tmp:
        yield tmp


def write_image(path, img, *, inputs=()):
    """Write ``img`` to ``path`` atomically (temporary file, then rename).

    Parameters
    ----------
    path : str or Path
        Destination; its suffix picks the format (PNG, JPEG, TIFF, BMP).
    img : ndarray
        As OpenCV writes it: HxW, HxWx3 (BGR) or HxWx4 (BGRA).
    inputs : sequence of paths
        Files that must not be overwritten.
    """
    import cv2

    p = check_output_path(path, *inputs)
    ok, buf = cv2.imencode(p.suffix, img)
    if not ok:
        raise InputError(f"cannot encode a {img.dtype} {img.shape} image as {p.suffix}")
    with output_file(p, *inputs) as tmp:
        try:
            _write_bytes(tmp, buf)
        except OSError as exc:
            raise InputError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
    return p


def _write_bytes(path, buf):
    """Write an encoded image and flush it to disk (a full disk shows here, not later)."""
    with open(path, "wb") as fh:
        fh.write(buf.tobytes())
        fh.flush()
        os.fsync(fh.fileno())
