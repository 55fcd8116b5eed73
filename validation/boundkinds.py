"""The bounds a CHECKS.toml case or ``ibrush validate`` can set: name -> (label, unit).

Its own module, without :mod:`validation.bounds`'s imports (scipy.ndimage, scikit-image, the report): the
command line builds every command's options, ``--max-error`` and the others of ``ibrush validate`` from this
table, at every ``ibrush`` start (``ibrush serve`` included), and :mod:`validation.bounds` re-exports it.
"""
from __future__ import annotations

#: name -> (what is measured, unit); unit is "fraction", "px" or "delta_e"
KINDS = {
    "rel_rmse": ("object-pixel relRMSE", "fraction"),
    "rel_rmse_noise_corrected": ("object-pixel relRMSE, reference noise taken out", "fraction"),
    "shadow_rel_rmse": ("relRMSE in the shadow region", "fraction"),
    "highlight_rel_rmse": ("relRMSE in the highlight region", "fraction"),
    "vertex_rel_rmse": ("vertex relRMSE", "fraction"),
    "vertex_rel_rmse_noise_corrected": ("vertex relRMSE, reference noise taken out", "fraction"),
    "shadow_ratio": ("shadow/surround luminance ratio, |PRT/Mitsuba - 1|", "fraction"),
    "highlight_offset_px": ("highlight position offset", "px"),
    "highlight_peak": ("highlight peak, |PRT/Mitsuba - 1|", "fraction"),
    "stroke_delta_e": ("max CIEDE2000 of the consistent strokes vs Mitsuba", "delta_e"),
}
