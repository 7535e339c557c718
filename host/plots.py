"""Figures of a run, after the paper's figures 1-5, drawn from log.csv (+ metrics.json)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .log import read_log, read_metrics  # noqa: E402

FIGURES = ("fig1_strain.png", "fig2_hysteresis.png", "fig3_inversion_error.png",
           "fig4_field.png", "fig5_surface.png")


def plot_run(run_dir: Path) -> list[Path]:
    """Draw the five figures into run_dir; returns their paths."""
    run_dir = Path(run_dir)
    log = read_log(run_dir / "log.csv")
    metrics_path = run_dir / "metrics.json"
    metrics = read_metrics(metrics_path) if metrics_path.exists() else {}
    title = _title(metrics)
    t = log["t"]
    paths = []

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax1.plot(t, log["eps_ref"] * 1e6, label="reference", lw=1.0)
    ax1.plot(t, log["eps"] * 1e6, label="strain", lw=1.0)
    ax1.set_ylabel("strain (µε)")
    ax1.legend(loc="upper right")
    ax2.plot(t, 100 * np.abs(log["eps"] - log["eps_ref"]) / np.abs(log["eps_ref"]), lw=0.8)
    ax2.set_ylabel("relative error (%)")
    ax2.set_xlabel("time (s)")
    paths.append(_save(fig, run_dir / FIGURES[0], title))

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(log["E"] / 1e6, log["eps"] * 1e6, lw=0.8)
    ax.set_xlabel("field E (MV/m)")
    ax.set_ylabel("strain (µε)")
    paths.append(_save(fig, run_dir / FIGURES[1], title))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, log["inv_err"] * 1e6, lw=0.8, label="inversion error e")
    if "e_max" in metrics and "b" in metrics:
        bound = metrics["e_max"] / metrics["b"] * 1e6
        ax.axhline(bound, color="k", ls="--", lw=0.8, label="±e_max/b")
        ax.axhline(-bound, color="k", ls="--", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("e (µε)")
    ax.legend(loc="lower right")
    paths.append(_save(fig, run_dir / FIGURES[2], title))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.step(t, log["E"] / 1e6, where="post", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("field E (MV/m)")
    paths.append(_save(fig, run_dir / FIGURES[3], title))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.step(t, log["s"] * 1e6, where="post", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("sliding surface s (µε)")
    paths.append(_save(fig, run_dir / FIGURES[4], title))
    return paths


def _title(metrics: dict) -> str:
    if not metrics:
        return ""
    return f"{metrics.get('engine', '?')} · scheme {metrics.get('scheme', '?')} · law {metrics.get('law', '?')}"


def _save(fig, path: Path, title: str) -> Path:
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
