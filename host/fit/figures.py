"""Figures of a fit: measured against fitted loops, residuals against time, parameter correlation."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

LABELS = {"eps": ("strain (µε)", 1e6), "P": ("polarization (C/m²)", 1.0)}


def plot_fit(out: Path, data, pred: dict, keys: list[str], corr) -> list[Path]:
    out = Path(out)
    paths = []
    chans = data.channels
    fig, axes = plt.subplots(1, len(chans), figsize=(6 * len(chans), 5), squeeze=False)
    for ax, c in zip(axes[0], chans):
        label, k = LABELS[c]
        ax.plot(data.E / 1e6, getattr(data, c) * k, ".", ms=2, label="measured", alpha=0.5)
        ax.plot(data.E / 1e6, pred[c] * k, "-", lw=0.8, label="fitted model")
        ax.set_xlabel("field E (MV/m)")
        ax.set_ylabel(label)
        ax.legend(loc="best")
    paths.append(_save(fig, out / "fit_loops.png"))

    fig, axes = plt.subplots(len(chans), 1, figsize=(8, 3 * len(chans)), squeeze=False, sharex=True)
    for ax, c in zip(axes[:, 0], chans):
        label, k = LABELS[c]
        ax.plot(data.t, (pred[c] - getattr(data, c)) * k, lw=0.6)
        ax.set_ylabel(f"residual, {label}")
    axes[-1, 0].set_xlabel("time (s)")
    paths.append(_save(fig, out / "fit_residuals.png"))

    fig, ax = plt.subplots(figsize=(1.2 * len(keys) + 3, 1.0 * len(keys) + 2.5))
    im = ax.imshow(np.asarray(corr, dtype=float), vmin=-1, vmax=1, cmap="coolwarm")
    ax.set_xticks(range(len(keys)), keys, rotation=45, ha="right")
    ax.set_yticks(range(len(keys)), keys)
    for i, row in enumerate(corr):
        for j, v in enumerate(row):
            ax.text(j, i, "-" if v is None or not np.isfinite(v) else f"{v:.2f}", ha="center", va="center")
    fig.colorbar(im, ax=ax, label="correlation")
    paths.append(_save(fig, out / "fit_correlation.png"))
    return paths


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
