"""TensorBoard writing: scalars grouped by prefix, reward heatmaps and figures as images,
hparams.

Dashboards only write; every number they show is computed elsewhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from matplotlib import colormaps
from torch import Tensor

__all__ = ["RunWriter", "reward_heatmap"]


def reward_heatmap(values: Tensor, rows: int, cols: int, *, scale: int = 24,
                   vmin: float | None = None, vmax: float | None = None) -> Tensor:
    """``[3, rows * scale, cols * scale]`` uint8 image of a state table on a grid (viridis).

    Cells are upscaled by ``scale`` (nearest neighbour) so a 5 x 5 grid is readable.
    ``vmin``/``vmax`` default to the table's range.
    """
    v = torch.as_tensor(values, dtype=torch.float64).cpu().reshape(rows, cols)
    lo = float(v.min()) if vmin is None else vmin
    hi = float(v.max()) if vmax is None else vmax
    norm = (v - lo) / (hi - lo) if hi > lo else torch.zeros_like(v)
    rgba = colormaps["viridis"](norm.clamp(0, 1).numpy())  # [rows, cols, 4] floats
    img = torch.from_numpy(rgba[..., :3]).permute(2, 0, 1)
    img = img.repeat_interleave(scale, 1).repeat_interleave(scale, 2)
    return (img * 255).round().to(torch.uint8)


class RunWriter:
    """A TensorBoard event writer for one run directory.

    Args:
        log_dir: where the event files go.

    Examples:
        >>> import tempfile
        >>> with RunWriter(tempfile.mkdtemp()) as w:
        ...     w.scalars("irl", {"margin": 0.5}, step=1)
    """

    def __init__(self, log_dir: str | Path):
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = Path(log_dir)
        self._writer = SummaryWriter(str(self.log_dir))

    def scalars(self, prefix: str, values: Mapping[str, float], step: int) -> None:
        """Write ``prefix/name`` scalars (non-finite values are skipped)."""
        for name, value in values.items():
            value = float(value)
            if value == value and abs(value) != float("inf"):
                self._writer.add_scalar(f"{prefix}/{name}", value, step)

    def heatmaps(self, tag: str, tables: Mapping[str, Tensor], rows: int, cols: int,
                 step: int = 0, *, shared_scale: bool = False) -> None:
        """One image per table under ``tag/name`` (optionally on a common colour scale)."""
        lo = hi = None
        if shared_scale:
            lo = min(float(t.min()) for t in tables.values())
            hi = max(float(t.max()) for t in tables.values())
        for name, table in tables.items():
            self._writer.add_image(f"{tag}/{name}", reward_heatmap(table, rows, cols, vmin=lo,
                                                                   vmax=hi), step)

    def hparams(self, hparams: Mapping[str, object], metrics: Mapping[str, float]) -> None:
        """One HParams-dashboard row: this run's hyper-parameters and final metrics."""
        clean = {k: (v if isinstance(v, (int, float, str, bool)) else str(v))
                 for k, v in hparams.items()}
        self._writer.add_hparams(clean, {f"hparam/{k}": float(v) for k, v in metrics.items()},
                                 run_name=".")

    def figure(self, tag: str, png: str | Path, step: int = 0) -> None:
        """A PNG written by :mod:`.figures`, as an image under ``tag``."""
        from matplotlib import image

        pixels = image.imread(str(png))  # [H, W, 4] floats in [0, 1]
        self._writer.add_image(tag, pixels[..., :3], step, dataformats="HWC")

    def text(self, tag: str, text: str, step: int = 0) -> None:
        self._writer.add_text(tag, text, step)

    def close(self) -> None:
        self._writer.flush()
        self._writer.close()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
