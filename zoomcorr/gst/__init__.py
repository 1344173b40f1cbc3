"""The GStreamer element: ``python/zoomcorr_filter.py`` is loaded by GStreamer's Python plugin loader.

``zoomcorr gst-plugin-path`` prints this folder; put it in ``GST_PLUGIN_PATH``.
"""

from pathlib import Path

#: The folder for GST_PLUGIN_PATH (the loader looks in its ``python/`` subfolder).
PLUGIN_PATH = Path(__file__).resolve().parent

