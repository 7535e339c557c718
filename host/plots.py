"""Figures of a run, after the paper's figures 1-5, drawn from log.csv (+ metrics.json).

Legends sit outside the axes (right of them), so they never cover data; error plots mark the
settle time; the field figure carries the DAC code on its right axis; the inversion-error
figure draws the +-e_max/b bound the law assumes and says when the run leaves it.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .log import read_log, read_metrics  # noqa: E402
from .report.text import bound_applies, ratio_text, run_title  # noqa: E402

FIGURES = ("fig1_strain.png", "fig2_hysteresis.png", "fig3_inversion_error.png",
           "fig4_field.png", "fig5_surface.png")
CAPTIONS = ("strain against the reference, and the relative error", "hysteresis: strain against field",
            "inversion error e against the bound ±e_max/b", "field and DAC code", "sliding surface s")
# what a directory without metrics.json loses
NEEDS_METRICS = ("titles (case, scheme, law, m, control rate, e_max)", "the ±e_max/b bound",
                 "the settle time")


def plot_run(run_dir: Path) -> list[Path]:
    """Draw the five figures into run_dir; returns their paths."""
    run_dir = Path(run_dir)
    log = read_log(run_dir / "log.csv")
    metrics_path = run_dir / "metrics.json"
    metrics = read_metrics(metrics_path) if metrics_path.exists() else {}
    paths = []
    for name, fig in figures(log, metrics):
        fig.savefig(run_dir / name, dpi=110)
        plt.close(fig)
        paths.append(run_dir / name)
    return paths


def _legend(ax) -> None:
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)


def _mark_settle(ax, metrics: dict) -> None:
    settle = metrics.get("settle_time")
    if settle:
        ax.axvspan(0.0, settle, color="0.9", lw=0, zorder=0)
        ax.axvline(settle, color="0.4", ls=":", lw=0.9, label=f"settled from t = {settle:g} s")


def _figure(title: str, **kw):
    fig = plt.figure(layout="constrained", **kw)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


def _code_axis(ax, log: dict) -> None:
    """The DAC code on the right axis of a field plot (E in MV/m), from the log's (code, field) pairs."""
    codes, fields = log["dac_code"], log["E"]
    if np.unique(codes).size < 2:
        return
    step, offset = np.polyfit(codes, fields / 1e6, 1)
    if step == 0:
        return
    sec = ax.secondary_yaxis("right", functions=(lambda e: (e - offset) / step, lambda c: offset + step * c))
    sec.set_ylabel("DAC code")


def figures(log: dict[str, np.ndarray], metrics: dict) -> list[tuple[str, plt.Figure]]:
    """The five figures of a run, (file name, figure), not yet saved."""
    title = run_title(metrics)
    t = log["t"]
    out = []

    fig = _figure(title, figsize=(9, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t, log["eps_ref"] * 1e6, label="reference εd", lw=1.0)
    ax1.plot(t, log["eps"] * 1e6, label="strain ε", lw=1.0)
    ax1.set_ylabel("strain (µε)")
    _legend(ax1)
    ax2.plot(t, 100 * np.abs(log["eps"] - log["eps_ref"]) / np.abs(log["eps_ref"]), lw=0.8,
             label="|ε − εd| / |εd|")
    _mark_settle(ax2, metrics)
    if "max_rel_err_settled" in metrics:
        ax2.axhline(100 * metrics["max_rel_err_settled"], color="C3", ls="--", lw=0.8,
                    label=f"max settled {100 * metrics['max_rel_err_settled']:.2f} %")
    ax2.set_ylabel("relative error (%)")
    ax2.set_xlabel("time (s)")
    _legend(ax2)
    out.append((FIGURES[0], fig))

    fig = _figure(title, figsize=(6.5, 5))
    ax = fig.subplots()
    ax.plot(log["E"] / 1e6, log["eps"] * 1e6, lw=0.8)
    ax.set_xlabel("field E (MV/m)")
    ax.set_ylabel("strain (µε)")
    out.append((FIGURES[1], fig))

    fig = _figure(title, figsize=(9, 4))
    ax = fig.subplots()
    ax.plot(t, log["inv_err"] * 1e6, lw=0.8, label="inversion error e")
    if metrics.get("e_max") is not None and metrics.get("b") and bound_applies(metrics):
        bound = metrics["e_max"] / metrics["b"] * 1e6
        ratio = metrics.get("inv_err_bound_ratio")
        state = "" if ratio is None else (f"\nsettled max = {ratio_text(ratio)}× bound" +
                                          (": EXCEEDED" if ratio > 1 else ""))
        ax.axhline(bound, color="k", ls="--", lw=0.8, label=f"±e_max/b = ±{bound:.3g} µε{state}")
        ax.axhline(-bound, color="k", ls="--", lw=0.8)
    _mark_settle(ax, metrics)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("e (µε)")
    _legend(ax)
    out.append((FIGURES[2], fig))

    fig = _figure(title, figsize=(9, 4))
    ax = fig.subplots()
    ax.step(t, log["E"] / 1e6, where="post", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("field E (MV/m)")
    _code_axis(ax, log)
    out.append((FIGURES[3], fig))

    fig = _figure(title, figsize=(9, 4))
    ax = fig.subplots()
    ax.step(t, log["s"] * 1e6, where="post", lw=0.8, label="s")
    _mark_settle(ax, metrics)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("sliding surface s (µε)")
    if metrics.get("settle_time"):
        _legend(ax)
    out.append((FIGURES[4], fig))
    return out
