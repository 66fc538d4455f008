"""Precision-recall plots as PNG (paper Figs. 6-8): one curve per size category, and runs compared."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from rvd.atomic import write_bytes_atomic
from rvd.drive import png_bytes
from rvd.evaluation.ap import SIZE_CATEGORIES, PRCurve

_COLOURS = {"all": "black", "small": "tab:red", "medium": "tab:orange", "large": "tab:blue"}
_STYLES = ("-", "--", ":", "-.")


def _figure():
    # matplotlib loads only when a figure is drawn (a heavy import).
    import matplotlib

    matplotlib.use("Agg")  # headless: never needs a display
    # matplotlib loads only when a figure is drawn (a heavy import).
    import matplotlib.pyplot as plt

    return plt


def figure_rgb(fig, dpi: float) -> np.ndarray:
    """A matplotlib figure drawn at ``dpi`` as an (H, W, 3) uint8 RGB image (Agg canvas)."""
    fig.set_dpi(dpi)
    fig.canvas.draw()
    return np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])


def save_figure_png(fig, path: str | Path, *, dpi: float = 120) -> Path:
    """Write a figure as PNG, atomically, through the project's one PNG encoder (:func:`rvd.drive.png_bytes`)."""
    return write_bytes_atomic(path, png_bytes(figure_rgb(fig, dpi)))


def _save(fig, path: str | Path) -> Path:
    return save_figure_png(fig, path, dpi=120)


def _label(name: str, curve: PRCurve) -> str:
    ap = "n/a" if curve.ap is None else f"{curve.ap:.3f}"
    return f"{name} (AP {ap}, {curve.n_truth} truth)"


def plot_pr_curves(curves: Mapping[str, PRCurve], path: str | Path, *, title: str = "") -> Path:
    """One PNG with a precision-recall curve per size category (``curves``: size -> PRCurve)."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(5, 4.5))
    for cat in SIZE_CATEGORIES:
        c = curves.get(cat)
        if c is None or c.ap is None:
            continue
        ax.plot(c.recall, c.precision, color=_COLOURS[cat], label=_label(cat, c))
    _axes(ax, title)
    p = _save(fig, path)
    plt.close(fig)
    return p


def plot_compare_runs(runs: Mapping[str, Mapping[str, PRCurve]], path: str | Path, *, title: str = "") -> Path:
    """Runs compared (paper Figs. 7-8): colour = size category, line style = run.

    ``runs`` maps a run's label (e.g. "RGB", "RGB + radar (concat)") to its size -> PRCurve.
    """
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 5))
    for k, (run, curves) in enumerate(runs.items()):
        for cat in SIZE_CATEGORIES:
            c = curves.get(cat)
            if c is None or c.ap is None:
                continue
            ax.plot(c.recall, c.precision, color=_COLOURS[cat], linestyle=_STYLES[k % len(_STYLES)],
                    label=_label(f"{run}: {cat}", c))
    _axes(ax, title)
    p = _save(fig, path)
    plt.close(fig)
    return p


def _axes(ax, title: str) -> None:
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower left", fontsize=7)
    ax.figure.tight_layout()
