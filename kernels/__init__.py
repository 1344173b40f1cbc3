"""OpenCL C sources (device code only), shipped as package data.

``division.h`` holds the division model's maths as inline functions, shared by
the kernels so it exists once on the device side. Read the sources with
:func:`zoomcorr.host.program.kernel_source`.
"""
