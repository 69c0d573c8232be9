"""PNG figures a person would rather look at than read (matplotlib, Agg backend).

- :func:`reward_maps`: two state tables side by side per panel (true and recovered reward,
  or expert and learner state visitation), one row per panel, the goal, danger cells and
  objects marked;
- :func:`convergence_curves`: a quantity per iteration, one line per run (SAMM-IRL's
  distance to mu~_E);
- :func:`metric_bars`: a metric per feature set and adversary, mean with one-std error bars;
- :func:`robustness_curves`: return against the attack radius, one line per attack (bars
  when an attack has one setting only, as on grids).

Figures only draw what they are given; every number is computed elsewhere. Files are
written atomically.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from ..atomic import atomic_write

__all__ = ["MapPanel", "convergence_curves", "metric_bars", "reward_maps",
           "robustness_curves"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


@dataclass(frozen=True)
class MapPanel:
    """One row of :func:`reward_maps`: a title, two state tables ``[S]`` on a ``rows x cols``
    grid (by default the true and the recovered reward; ``labels`` names them), and cells
    to mark (``goal``, ``danger``, ``objects`` as ``(row, col)``)."""

    title: str
    true_reward: Tensor
    recovered: Tensor
    rows: int
    cols: int
    goal: tuple[int, int] | None = None
    danger: Sequence[tuple[int, int]] = ()
    objects: Sequence[tuple[int, int]] = ()
    labels: tuple[str, str] = ("true", "recovered")
    log_scale: bool = False  # logarithmic colour scale over four decades (visitation)
    shared_scale: bool = False  # one colour scale for both tables (comparable quantities)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110,
                                              bbox_inches="tight"), binary=True)
    _pyplot().close(fig)
    return path


def _image_and_norm(img: Tensor, scale_from: Sequence[Tensor], log: bool):
    """``(pixels, norm)`` for imshow: the colour range of the tables in ``scale_from``, on a
    log scale over the four decades below their peak when ``log`` (visits at rounding level
    would otherwise set the scale)."""
    from matplotlib.colors import LogNorm, Normalize

    img, scale_from = img.cpu(), [t.cpu() for t in scale_from]
    hi = max(float(t.max()) for t in scale_from)
    if log and hi > 0:
        positive = [float(t[t > 0].min()) for t in scale_from if bool((t > 0).any())]
        lo = max(min(positive), hi * 1e-4)
        return img.clamp_min(lo).numpy(), LogNorm(vmin=lo, vmax=max(hi, lo * (1 + 1e-9)))
    lo = min(float(t.min()) for t in scale_from)
    return img.numpy(), Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1e-12)


def reward_maps(path: str | Path, panels: Sequence[MapPanel], *, suptitle: str = "") -> Path:
    """Write a figure of each panel's two heatmaps side by side (each map on its own colour
    scale, since a reward is recovered up to scale and shift, unless the panel asks for a
    shared one). Returns the path."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 2, figsize=(7.2, 3.3 * len(panels)), squeeze=False)
    for row, panel in zip(axes, panels, strict=True):
        first, second = panel.labels
        tables = [torch.as_tensor(v, dtype=torch.float64).reshape(panel.rows, panel.cols)
                  for v in (panel.true_reward, panel.recovered)]
        for ax, name, img in zip(row, (first, second), tables, strict=True):
            pixels, norm = _image_and_norm(img, tables if panel.shared_scale else [img],
                                           panel.log_scale)
            im = ax.imshow(pixels, cmap="viridis", norm=norm)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
            for cells, marker, colour in ((panel.danger, "x", "red"),
                                          (panel.objects, "o", "white")):
                if cells:
                    rs, cs = zip(*cells, strict=True)
                    ax.scatter(cs, rs, marker=marker, c=colour, s=28, linewidths=1.5)
            if panel.goal is not None:
                ax.scatter([panel.goal[1]], [panel.goal[0]], marker="*", c="gold", s=90,
                           edgecolors="black", linewidths=0.6)
            ax.set_title(f"{panel.title}\n{name}" if name == first else f"\n{name}",
                         fontsize=8, loc="left" if name == first else "center")
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    if suptitle:
        fig.suptitle(suptitle, fontsize=10, y=1.0)
    return _save(fig, path)


def metric_bars(path: str | Path, values: Mapping[str, Mapping[str, Sequence[float]]], *,
                metric: str, title: str = "") -> Path:
    """Write a grouped bar chart: ``values[group][series]`` is the list of a metric's
    samples (e.g. feature set -> adversary -> per-layout-and-seed values); bars show the
    mean, error bars one standard deviation; NaN samples are dropped. Returns the path."""
    plt = _pyplot()
    groups = list(values)
    series = list(dict.fromkeys(s for g in groups for s in values[g]))
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(groups) * max(len(series), 1)), 3.6))
    for j, name in enumerate(series):
        means, stds = [], []
        for g in groups:
            v = [x for x in values[g].get(name, ()) if not math.isnan(x)]
            means.append(sum(v) / len(v) if v else math.nan)
            stds.append(float(torch.tensor(v).std()) if len(v) > 1 else 0.0)
        xs = [i + (j - (len(series) - 1) / 2) * width for i in range(len(groups))]
        ax.bar(xs, means, width, yerr=stds, capsize=2, label=name)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, rotation=25, ha="right", fontsize=8)
    ax.set_ylabel(metric)
    ax.axhline(0, color="black", linewidth=0.6)
    ax.legend(fontsize=8, ncols=min(len(series), 4))
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def convergence_curves(path: str | Path,
                       panels: Mapping[str, Mapping[str, Sequence[float]]], *,
                       ylabel: str, title: str = "", log: bool = True) -> Path:
    """Write a quantity per iteration (0, 1, ...): ``panels[name][label]`` is one run's
    values, a subplot per panel (methods whose iterations differ, e.g. Algorithm 3's
    iterations and an MCE optimiser's steps) and a line per run; non-positive values are
    left out of a ``log`` axis. Returns the path."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    for ax, (name, series) in zip(axes[0], panels.items(), strict=True):
        for label, ys in series.items():
            points = [(i, float(y)) for i, y in enumerate(ys)
                      if math.isfinite(float(y)) and (float(y) > 0 or not log)]
            if points:
                xs, vs = zip(*points, strict=True)
                ax.plot(xs, vs, marker=".", markersize=3, linewidth=1.2, label=label)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("iteration")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel(ylabel)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, Path(path))


def robustness_curves(path: str | Path, values: Mapping[str, Mapping[str, tuple[float, float]]],
                      *, title: str = "") -> Path:
    """``values[attack][eps] = (mean, std)`` of the return; ``eps`` keys are numbers written
    as strings (a curve per attack) or one label per attack (bars)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    numeric = all(_is_number(k) for by in values.values() for k in by)
    for i, (attack, by_eps) in enumerate(values.items()):
        means = [m for m, _ in by_eps.values()]
        stds = [s for _, s in by_eps.values()]
        if numeric:
            xs = [float(k) for k in by_eps]
            ax.errorbar(xs, means, yerr=stds, marker="o", capsize=3, label=attack)
        else:
            ax.bar([i], means, yerr=stds, capsize=3, label=attack)
    if numeric:
        ax.set_xlabel("eps (L-inf radius of the attack)")
    else:
        ax.set_xticks(range(len(values)), list(values))
    ax.set_ylabel("return")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, Path(path))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
