"""The paper's flight figure: predicted vs measured state variables, smoothed errors, fault marked.

Pure matplotlib (Agg), fed with arrays, so the demo (from its MCAP bag) and the detection benchmark
(from headless flights) draw the same figure.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np

PREDICTED_COLOUR = "tab:green"  # the paper: predictions green, measurements blue
MEASURED_COLOUR = "tab:blue"
FAULT_COLOUR = "tab:red"
STOP_COLOUR = "black"


@dataclass
class FlightFigureData:
    """Everything the figure shows, on one time axis (seconds)."""

    time: np.ndarray  # (T,)
    names: List[str]  # variable names of the columns below
    measured: np.ndarray  # (T, D)
    predicted: np.ndarray  # (T, D), NaN where no prediction covered the step
    obs_error: Optional[np.ndarray] = None  # (T,) smoothed observation error (NaN = unknown yet)
    reward_error: Optional[np.ndarray] = None  # (T,)
    score: Optional[np.ndarray] = None  # (T,) the score that drives the stop
    score_threshold: Optional[float] = None
    fault_intervals: List[tuple] = field(default_factory=list)  # [(start, end or None)]
    stop_time: Optional[float] = None
    horizon_label: str = ""

    def __post_init__(self) -> None:
        steps = len(self.time)
        for name in ("measured", "predicted"):
            value = getattr(self, name)
            if value.shape != (steps, len(self.names)):
                raise ValueError(f"{name}: expected shape {(steps, len(self.names))}, got {value.shape}")
        for name in ("obs_error", "reward_error", "score"):
            value = getattr(self, name)
            if value is not None and value.shape != (steps,):
                raise ValueError(f"{name}: expected shape {(steps,)}, got {value.shape}")


def draw_flight_figure(
    trace: FlightFigureData, path: str, variables: Optional[Sequence[str]] = None, title: str = ""
) -> str:
    """Draw the figure to ``path`` (PNG); ``variables`` picks the state rows (default: all)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = list(variables) if variables else list(trace.names)
    unknown = [v for v in chosen if v not in trace.names]
    if unknown:
        raise ValueError(f"unknown variables {unknown}; known: {trace.names}")
    error_rows = [
        (label, series)
        for label, series in (
            ("obs. error, eq. 1\n(at base step t)", trace.obs_error),
            ("reward error, eq. 2\n(at base step t)", trace.reward_error),
            ("stop score", trace.score),
        )
        if series is not None
    ]
    rows = len(chosen) + len(error_rows)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 1.35 * rows + 0.8), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, name in zip(axes, chosen):
        col = trace.names.index(name)
        ax.plot(trace.time, trace.measured[:, col], color=MEASURED_COLOUR, lw=1.2, label="measured")
        ax.plot(trace.time, trace.predicted[:, col], color=PREDICTED_COLOUR, lw=1.0, label="predicted")
        ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=8)
    for ax, (label, series) in zip(axes[len(chosen):], error_rows):
        ax.plot(trace.time, series, color="tab:orange", lw=1.2)
        if label == "stop score" and trace.score_threshold is not None:
            ax.axhline(trace.score_threshold, color="gray", ls="--", lw=0.8, label="threshold")
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
    for ax in axes:
        for start, end in trace.fault_intervals:
            ax.axvline(start, color=FAULT_COLOUR, lw=1.0)
            if end is not None and end > start:
                ax.axvspan(start, end, color=FAULT_COLOUR, alpha=0.12)
        if trace.stop_time is not None:
            ax.axvline(trace.stop_time, color=STOP_COLOUR, ls=":", lw=1.0)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    handles = [
        plt.Line2D([], [], color=MEASURED_COLOUR, label="measured"),
        plt.Line2D([], [], color=PREDICTED_COLOUR, label=f"predicted {trace.horizon_label}".strip()),
        plt.Line2D([], [], color=FAULT_COLOUR, label="fault onset"),
    ]
    if trace.stop_time is not None:
        handles.append(plt.Line2D([], [], color=STOP_COLOUR, ls=":", label="emergency stop"))
    # Title on top, the legend under it, the axes below both.
    legend_top = 1.0 - (0.3 if title else 0.05) / fig.get_figheight()
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, legend_top))
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, y=0.997, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, legend_top - 0.25 / fig.get_figheight()))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def aligned_predictions(
    base_steps: np.ndarray, predictions: np.ndarray, steps: int, horizon: int
) -> np.ndarray:
    """Predicted value for each step s from the prediction made at s - horizon (NaN if none).

    ``base_steps`` (M,) are the base steps t of ``predictions`` (M, n, D), which cover t+1..t+n.
    """
    if predictions.ndim != 3 or predictions.shape[0] != len(base_steps):
        raise ValueError(f"predictions: expected (M, n, D) with M={len(base_steps)}, got {predictions.shape}")
    if not 1 <= horizon <= predictions.shape[1]:
        raise ValueError(f"horizon: must be in 1..{predictions.shape[1]}, got {horizon}")
    out = np.full((steps, predictions.shape[2]), np.nan)
    for base, pred in zip(base_steps.astype(int), predictions):
        target = base + horizon
        if 0 <= target < steps:
            out[target] = pred[horizon - 1]
    return out
