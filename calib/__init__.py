"""The offline side of zoomcorr: everything that runs on the ground.

Uses :mod:`zoomcorr.host` (the model, the device code); never the reverse.
"""
