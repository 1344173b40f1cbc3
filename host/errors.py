"""The package's exception types.

Every error zoomcorr raises on purpose derives from :class:`ZoomcorrError`.
Errors caused by what the caller passed also derive from :class:`ValueError`,
so ``except ValueError`` keeps working for code that does not know zoomcorr.
"""


class ZoomcorrError(Exception):
    """Base class of every error raised by zoomcorr."""


class InputError(ZoomcorrError, ValueError):
    """A value passed by the caller is wrong (type, shape, range, file content)."""


class DomainError(InputError):
    """Distortion parameters outside the division model's valid domain."""


class DeviceError(ZoomcorrError, RuntimeError):
    """No usable OpenCL platform or device."""


class KernelBuildError(ZoomcorrError, RuntimeError):
    """An OpenCL program failed to build; the message holds the options and the log."""
