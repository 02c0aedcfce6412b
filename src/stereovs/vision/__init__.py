"""Vision: line detection, sub-pixel tracking, stereo matching and reconstruction on images.

Modules: ``render`` (test images with exact coverage), ``detect`` (line detectors), ``fit``
(TLS and robust refits), ``track`` (tracking around a prediction), ``associate`` (matching),
``calibration`` (calibration files), ``pipeline`` (the stereo line tracker), ``in_the_loop``
(the simulator's image measurement mode).
"""
