"""Report of a sweep: DIR/summary.md and figures, from DIR/results.csv and DIR/sweep.json.

* sweep_<metric>_vs_<key>.png — each metric against each swept key: the samples, and the trend
  (mean of equal-count bins; the mean per value for a grid key).
* sweep_hist_<metric>.png — histogram of each numeric metric over the samples that ran.
* sweep_heatmap_<metric>.png — for a two-key grid: the first numeric metric over the grid (mean
  per grid point), points where the e_max bound did not hold marked x.
* summary.md — counts, cost per sample, the statistics of each metric, the worst samples with
  their values, and the failed samples with their errors.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .run import read_results  # noqa: E402
from .sample import COST_COLUMNS  # noqa: E402

WORST = 10
BOUND = "e_max_bound_held"


def _num(v: str) -> float:
    if v in ("true", "false"):
        return 1.0 if v == "true" else 0.0
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def write_report(out: Path) -> Path:
    out = Path(out)
    meta = json.loads((out / "sweep.json").read_text())
    spec = meta["spec"]
    keys = list(spec["grid"]) + list(spec["random"])
    metrics = list(spec["sweep"]["metrics"])
    rows = sorted(read_results(out / "results.csv").values(), key=lambda r: int(r["sample"]))
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] != "ok"]
    col = {c: np.array([_num(r[c]) for r in ok]) for c in keys + metrics + list(COST_COLUMNS) + ["wall_s"]}
    numeric = [m for m in metrics if m != BOUND and np.isfinite(col[m]).any()]
    for old in out.glob("sweep_*.png"):
        old.unlink()
    figures = []
    for m in numeric + ([BOUND] if BOUND in metrics else []):
        for k in keys:
            figures.append(_scatter(out, col[k], col[m], k, m, k in spec["grid"]))
    for m in numeric:
        figures.append(_hist(out, col[m], m))
    if len(spec["grid"]) == 2 and numeric and ok:
        figures.append(_heatmap(out, spec["grid"], col, numeric[0]))
    lines = _summary(meta, rows, ok, failed, col, keys, metrics, numeric, figures)
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _fmt(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.4g}"


def _summary(meta, rows, ok, failed, col, keys, metrics, numeric, figures) -> list[str]:
    spec = meta["spec"]
    sw = spec["sweep"]
    L = [f"# Sweep: {len(rows)} of {meta['samples']} samples, {len(ok)} ok, {len(failed)} failed", "",
         f"Engine {sw['engine']}, scheme {sw['scheme']}, law {sw['law']}, seed {sw['seed']}; base config "
         f"{meta['base_config_hash'][:12]}, spec {meta['spec_fingerprint'][:12]}.", "", "## Swept", ""]
    for k, v in spec["grid"].items():
        L.append(f"- `{k}`: grid {v}")
    for k, d in spec["random"].items():
        params = ", ".join(f"{p} = {d[p]:g}" for p in d if p != "distribution")
        L.append(f"- `{k}`: {d['distribution']} ({params})")
    if ok:
        L += ["", "## Cost per sample (s, mean / max over the samples that ran)", "",
              "| tables | build | run | whole sample |", "|---|---|---|---|",
              "| " + " | ".join(f"{np.nanmean(col[c]):.3g} / {np.nanmax(col[c]):.3g}"
                                for c in (*COST_COLUMNS, "wall_s")) + " |"]
        L += ["", "## Metrics", "", "| metric | min | median | mean | max |", "|---|---|---|---|---|"]
        for m in numeric:
            v = col[m][np.isfinite(col[m])]
            L.append(f"| {m} | {_fmt(v.min())} | {_fmt(np.median(v))} | {_fmt(v.mean())} | {_fmt(v.max())} |")
        if BOUND in metrics:
            held = int(np.nansum(col[BOUND]))
            L += ["", f"e_max bound held in {held} of {len(ok)} samples ({100 * held / len(ok):.1f} %)."]
        if numeric:
            m = numeric[0]
            order = np.argsort(-np.nan_to_num(col[m], nan=-np.inf))[:WORST]
            L += ["", f"## Worst samples by {m}", "",
                  "| sample | " + " | ".join(keys + metrics) + " |", "|---" * (1 + len(keys) + len(metrics)) + "|"]
            for i in order:
                r = ok[i]
                L.append(f"| {r['sample']} | " + " | ".join(_fmt(_num(r[c])) if c != BOUND else r[c]
                                                          for c in keys + metrics) + " |")
    if failed:
        L += ["", f"## Failed samples ({len(failed)})", "", "| sample | " + " | ".join(keys) + " | error |",
              "|---" * (2 + len(keys)) + "|"]
        for r in failed[:50]:
            L.append(f"| {r['sample']} | " + " | ".join(_fmt(_num(r[k])) for k in keys) + f" | {r['error']} |")
        if len(failed) > 50:
            L.append(f"| … | {len(failed) - 50} more in results.csv |")
    L += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    return L


def _scatter(out: Path, x, y, key: str, metric: str, grid: bool) -> Path:
    fig, ax = plt.subplots(figsize=(6, 4))
    good = np.isfinite(x) & np.isfinite(y)
    ax.plot(x[good], y[good], "o", ms=3, alpha=0.6, label="samples")
    if good.sum() >= 2:
        if grid:
            xs = np.unique(x[good])
            ys = [y[good][x[good] == v].mean() for v in xs]
        else:
            order = np.argsort(x[good])
            bins = np.array_split(order, max(1, min(10, good.sum() // 5)))
            xs = [x[good][b].mean() for b in bins]
            ys = [y[good][b].mean() for b in bins]
        ax.plot(xs, ys, "s-", ms=4, lw=2, color="C3", label="trend (bin means)")
    ax.set_xlabel(key)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / f"sweep_{metric}_vs_{key.replace('.', '_')}.png")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _hist(out: Path, y, metric: str) -> Path:
    fig, ax = plt.subplots(figsize=(6, 4))
    y = y[np.isfinite(y)]
    ax.hist(y, bins=max(5, min(40, y.size // 4)))
    ax.set_xlabel(metric)
    ax.set_ylabel("samples")
    ax.grid(alpha=0.3)
    return _save(fig, out / f"sweep_hist_{metric}.png")


def _heatmap(out: Path, grid: dict, col: dict, metric: str) -> Path:
    (kx, vx), (ky, vy) = list(grid.items())
    z = np.full((len(vy), len(vx)), np.nan)
    held = np.full_like(z, np.nan)
    for i, b in enumerate(vy):
        for j, a in enumerate(vx):
            sel = (col[kx] == a) & (col[ky] == b)
            if sel.any():
                z[i, j] = np.nanmean(col[metric][sel])
                if BOUND in col:
                    held[i, j] = np.nanmin(col[BOUND][sel])
    fig, ax = plt.subplots(figsize=(6, 4.5))
    im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(vx)), [f"{v:g}" for v in vx])
    ax.set_yticks(range(len(vy)), [f"{v:g}" for v in vy])
    for i in range(len(vy)):
        for j in range(len(vx)):
            if held[i, j] == 0:
                ax.text(j, i, "x", ha="center", va="center", color="w", fontsize=12)
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_title(f"{metric} (x: e_max bound not held)" if BOUND in col else metric, fontsize=9)
    return _save(fig, out / f"sweep_heatmap_{metric}.png")
