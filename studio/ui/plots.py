"""uPlot settings both viser pages share (the studio's live curves, the replay's timeline).

On the env step -> browser frame path these are the last touch before viser sends a plot: the
server sets both axes' ranges, because viser's uPlot keeps the x range of the (empty) data a plot
was created with and takes our NaN gaps for values when it ranges y itself. No learning code here.
"""

from __future__ import annotations

import numpy as np

NOT_TIME = {"x": {"time": False}}  # the x axis counts episodes or steps, not seconds since the epoch


def uplot_scales(x: np.ndarray, *ys: np.ndarray) -> dict:
    """Both axes' ranges for a plot of ``ys`` over ``x``, padded a little, NaN ignored."""
    x_range = [float(np.min(x)) - 0.5, float(np.max(x)) + 0.5] if x.size else [0.0, 1.0]
    return {"x": {"time": False, "auto": False, "range": x_range}, "y": {"auto": False, "range": padded_range(*ys)}}


def padded_range(*series: np.ndarray) -> list[float]:
    """[low, high] of the finite values of ``series``, padded by 5% ([0, 1] for none)."""
    values = np.concatenate([np.asarray(v, np.float64) for v in series]) if series else np.zeros(0)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return [0.0, 1.0]
    low, high = float(values.min()), float(values.max())
    pad = max(1e-3, 0.05 * (high - low), 0.05 * abs(high))
    return [low - pad, high + pad]
