"""The paper's visual figure: measured frames, the world model's predicted frames and the per-pixel
prediction-error heatmap next to them, with eq. 1 (mean absolute pixel error) over the episode.

Pure matplotlib (Agg) and PIL, fed with arrays. Unlike the paper's figure, each panel is one frame
(not the mean over 16 steps); the heatmap is |predicted - measured| averaged over the colour
channels, in pixel units ([0, 1]).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Tuple

import numpy as np

HEATMAP_CMAP = "inferno"
HEATMAP_MAX = 1.0  # pixel errors lie in [0, 1]: the heatmap's colour scale is fixed to it
FAULT_COLOUR = "tab:red"
STOP_COLOUR = "black"


def error_heatmap(measured: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """(H, W, C) frames -> (H, W) per-pixel |predicted - measured| averaged over the channels."""
    if measured.shape != predicted.shape or measured.ndim != 3:
        raise ValueError(f"frames must be two (H, W, C) arrays of one shape, got {measured.shape} and "
                         f"{predicted.shape}")
    return np.abs(predicted.astype(np.float64) - measured).mean(-1)


def save_heatmap(heatmap: np.ndarray, path: Path) -> Path:
    """Write an (H, W) heatmap as an H x W RGB PNG (one image pixel per frame pixel)."""
    from matplotlib import colormaps
    from PIL import Image

    rgba = colormaps[HEATMAP_CMAP](np.clip(heatmap / HEATMAP_MAX, 0.0, 1.0))
    Image.fromarray((rgba[..., :3] * 255).round().astype(np.uint8)).save(path)
    return path


@dataclass
class ImageFigureData:
    """One episode's frames (flattened) and eq. 1, on one step axis."""

    shape: Tuple[int, int, int]  # (H, W, C) of a frame
    measured: np.ndarray  # (T + 1, H*W*C)
    predicted: np.ndarray  # (T + 1, H*W*C), NaN where no prediction covered the step
    eq1: np.ndarray  # (T + 1,) smoothed eq. 1 at base steps (NaN where none)
    dt: float
    change_step: Optional[int] = None
    stop_step: Optional[int] = None
    horizon_label: str = ""

    def __post_init__(self) -> None:
        size = int(np.prod(self.shape))
        for name in ("measured", "predicted"):
            value = getattr(self, name)
            if value.ndim != 2 or value.shape[1] != size:
                raise ValueError(f"{name}: expected (T + 1, {size}) flattened {self.shape} frames, got {value.shape}")
        if self.predicted.shape != self.measured.shape or self.eq1.shape != (self.measured.shape[0],):
            raise ValueError(f"predicted {self.predicted.shape} and eq1 {self.eq1.shape} must match measured "
                             f"{self.measured.shape} in steps")

    def frame(self, which: str, step: int) -> np.ndarray:
        """The ``which`` ("measured" / "predicted") frame of ``step`` as (H, W, C)."""
        return getattr(self, which)[step].reshape(self.shape)


def shown_steps(data: ImageFigureData, offsets: Sequence[int]) -> list:
    """``change_step + offset`` for each offset (0 without a change) that lies in the episode and
    has a prediction."""
    base = data.change_step or 0
    steps = [base + o for o in offsets]
    return [s for s in steps if 0 <= s < data.measured.shape[0] and np.isfinite(data.predicted[s]).all()]


def draw_image_figure(data: ImageFigureData, path: Path, steps: Sequence[int], title: str = "") -> Path:
    """Columns = ``steps``; rows = measured frame, predicted frame, error heatmap; eq. 1 below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = max(len(steps), 1)
    fig = plt.figure(figsize=(2.0 * cols + 1.0, 8.0))
    grid = fig.add_gridspec(4, cols, height_ratios=(1, 1, 1, 1.1))
    image = None
    for c, step in enumerate(steps):
        measured, predicted = data.frame("measured", step), data.frame("predicted", step)
        for r, (label, pixels) in enumerate((("measured", measured), (f"predicted\n{data.horizon_label}", predicted))):
            ax = fig.add_subplot(grid[r, c])
            ax.imshow(np.clip(pixels, 0.0, 1.0))
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(label, fontsize=8)
        ax = fig.add_subplot(grid[2, c])
        image = ax.imshow(error_heatmap(measured, predicted), cmap=HEATMAP_CMAP, vmin=0.0, vmax=HEATMAP_MAX)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlabel(f"step {step}", fontsize=8)
        if c == 0:
            ax.set_ylabel("|error|", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=fig.axes[-1], fraction=0.046, pad=0.04)
    ax = fig.add_subplot(grid[3, :])
    time = np.arange(data.measured.shape[0]) * data.dt
    ax.plot(time, data.eq1, color="tab:orange", lw=1.2)
    ax.set_ylabel("obs. error, eq. 1\n(mean |pixel error|)", fontsize=8)
    ax.set_xlabel("time [s]")
    if data.change_step is not None:
        ax.axvline(data.change_step * data.dt, color=FAULT_COLOUR, lw=1.0, label="push")
    if data.stop_step is not None:
        ax.axvline(data.stop_step * data.dt, color=STOP_COLOUR, ls=":", lw=1.0, label="emergency stop")
    for step in steps:
        ax.axvline(step * data.dt, color="gray", lw=0.5, ls="--")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
