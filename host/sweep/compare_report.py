"""Report of a comparison (``hemsmc compare``): DIR/summary.md, compare.json and figures.

* summary.md — the table first: per control rate and plant, rows law, columns reference, cells settled
  rms / max error in % of the reference's range; a loop that went unstable or saturated is flagged in
  its cell, never left as a bare number. Then where hemsmc stands against a lab's PI (its best law at
  the lowest rate against the tuned PI at the highest), the tuned gains, and the figures.
* compare_rms_by_reference.png — rms error per reference and law, a panel per rate and plant.
* compare_rms_vs_rate.png — rms error against the control rate, a line per law, a panel per reference.
* compare_traces.png — the tracking error of the laws over each other for one period of each
  reference (at the lowest rate, first plant; rerun natively for the traces).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hemsmc.codegen import config as C  # noqa: E402
from hemsmc.codegen.science.control import INVERSE_LAWS  # noqa: E402

from .run import read_results  # noqa: E402


def _f(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def cell_text(row: dict | None) -> str:
    """'0.070 / 0.260' (% of range), flagged when the loop did not hold."""
    if row is None:
        return "–"
    if row["status"] != "ok":
        return "failed"
    rms, mx = 100 * _f(row["rms_range_err_settled"]), 100 * _f(row["max_range_err_settled"])
    status = row.get("loop_status", "ok")
    if status == "unstable":
        return f"**UNSTABLE** ({rms:.3g} / {mx:.3g})"
    text = f"{rms:.3f} / {mx:.3f}"
    return f"**SATURATED** {text}" if status == "saturated" else text


def control_rate(base_raw: dict, spec, rate: str, plant: str) -> float:
    cfg = C.from_dict(spec.raw_of(base_raw, next(iter(spec.laws)), None, rate, plant))
    return 1.0 / (cfg.simulation.h * cfg.simulation.control_period)


def law_kind(base_raw: dict, spec, law: str) -> str:
    rate, plant = next(iter(spec.rates)), next(iter(spec.plants))
    return C.from_dict(spec.raw_of(base_raw, law, None, rate, plant)).controller.law


def cells(out: Path) -> dict:
    """The rows of DIR/results.csv by (law, reference, rate, plant)."""
    rows = read_results(Path(out) / "results.csv")
    return {tuple(r[k] for k in ("law", "reference", "rate", "plant")): r for r in rows.values()}


def tables(by: dict, spec) -> list[tuple[str, list[str], list[list[str]]]]:
    """The comparison's tables, one per rate and plant: (title, header, rows: law, then a cell per
    reference)."""
    refs = list(spec.references)
    return [(f"{rate} · plant {plant}", ["law"] + refs,
             [[law] + [cell_text(by.get((law, ref, rate, plant))) for ref in refs] for law in spec.laws])
            for rate in spec.rates for plant in spec.plants]


def _held(by: dict, key) -> bool:
    return key in by and by[key]["status"] == "ok" and by[key].get("loop_status") == "ok"


def against_pi(by: dict, base_raw: dict, spec) -> tuple[str, str, list[dict]]:
    """Where hemsmc stands against a lab's PI: per plant and reference, the best inverse-based law at the
    lowest rate against the tuned PI at the highest (the same rate when the spec has one). Returns
    (lowest rate, highest rate, rows); no rows without both kinds of law."""
    laws, rates, plants = list(spec.laws), list(spec.rates), list(spec.plants)
    kinds = {law: law_kind(base_raw, spec, law) for law in laws}
    ours = [law for law in laws if kinds[law] in INVERSE_LAWS]
    pis = [law for law in laws if kinds[law] == "pi"]
    hz = {r: control_rate(base_raw, spec, r, plants[0]) for r in rates}
    lo, hi = min(rates, key=hz.get), max(rates, key=hz.get)
    stand = []
    for plant in plants:
        for ref in spec.references:
            mine = [(_f(by[(law, ref, lo, plant)]["rms_range_err_settled"]), law) for law in ours
                    if _held(by, (law, ref, lo, plant))]
            theirs = [_f(by[(law, ref, hi, plant)]["rms_range_err_settled"]) for law in pis
                      if _held(by, (law, ref, hi, plant))]
            if mine and theirs:
                rms, law = min(mine)
                stand.append(dict(plant=plant, reference=ref, law=law, rms=rms, pi_rms=min(theirs),
                                  ratio=rms / min(theirs)))
    return lo, hi, stand


HOLD_TEXT = ("Settled tracking error in % of the reference's range (peak to peak): **rms / max**. "
             "UNSTABLE: a settled rms error above half the range, an error of twice the range, or no finite "
             "error; SATURATED: the output sat at an end of its range for more than 1 % of the settled run.")


def write_compare_report(out: Path, base_raw: dict, spec, traces: bool = True) -> Path:
    out = Path(out)
    by = cells(out)
    laws, refs, rates, plants = list(spec.laws), list(spec.references), list(spec.rates), list(spec.plants)
    L = ["# Comparison of controllers", "", HOLD_TEXT, ""]
    for title, header, rows in tables(by, spec):
        L += [f"## {title}", "", "| " + " | ".join(header) + " |", "|---|" + "---|" * (len(header) - 1)]
        L += ["| " + " | ".join(row) + " |" for row in rows] + [""]
    lo, hi, stand = against_pi(by, base_raw, spec)
    if stand:
        L += [f"## Against a lab's PI: the best hemsmc law at {lo} against the tuned PI at {hi}", "",
              "| plant | reference | best hemsmc law | its rms % | PI rms % | ratio |", "|---|---|---|---|---|---|"]
        L += [f"| {s['plant']} | {s['reference']} | {s['law']} | {100 * s['rms']:.3f} | {100 * s['pi_rms']:.3f} | "
              f"{s['ratio']:.2f} |" for s in stand] + [""]
    if spec.tuned:
        L += ["## Tuned gains (hemsmc tune, on the base reference, robust to the loop gain ±30 %)", "",
              "| rate | plant | law | kp | ki (1/s) |", "|---|---|---|---|---|"]
        for key, g in spec.tuned.items():
            rate, plant, law = key.split("|")
            L.append(f"| {rate} | {plant} | {law} | {g['controller.kp']:.4g} | {g['controller.ki']:.4g} |")
        L.append("")
    figures = [_bars(out, by, laws, refs, rates, plants),
               _vs_rate(out, by, laws, refs, rates, plants[0], [control_rate(base_raw, spec, r, plants[0]) for r in rates])]
    if traces:
        figures.append(_traces(out, base_raw, spec, laws, refs, rates[0], plants[0]))
    L += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures] + [""]
    failed = [r for r in by.values() if r["status"] != "ok"]
    if failed:
        L += ["## Failed runs", "", "| law | reference | rate | plant | error |", "|---|---|---|---|---|"]
        L += [f"| {r['law']} | {r['reference']} | {r['rate']} | {r['plant']} | {r['error']} |" for r in failed]
    (out / "summary.md").write_text("\n".join(L) + "\n")
    (out / "compare.json").write_text(json.dumps(dict(against_pi=stand, lowest_rate=lo, highest_rate=hi,
                                                      tuned=spec.tuned,
                                                      cells={"|".join(k): {m: by[k].get(m) for m in spec.metrics}
                                                             for k in by}), indent=2) + "\n")
    return out / "summary.md"


def _rms(by, key) -> float:
    r = by.get(key)
    if r is None or r["status"] != "ok" or r.get("loop_status") != "ok":
        return math.nan
    return 100 * _f(r["rms_range_err_settled"])


def _bars(out, by, laws, refs, rates, plants) -> Path:
    panels = [(r, p) for r in rates for p in plants]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.8), squeeze=False, sharey=True)
    width = 0.8 / len(laws)
    for ax, (rate, plant) in zip(axes[0], panels):
        for i, law in enumerate(laws):
            vals = [_rms(by, (law, ref, rate, plant)) for ref in refs]
            ax.bar(np.arange(len(refs)) + i * width, vals, width, label=law)
        ax.set_xticks(np.arange(len(refs)) + 0.4 - width / 2, refs, rotation=30, ha="right")
        ax.set_yscale("log")
        ax.set_title(f"{rate}, plant {plant}", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][0].set_ylabel("settled rms error, % of range (missing: flagged)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "compare_rms_by_reference.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _vs_rate(out, by, laws, refs, rates, plant, hz) -> Path:
    fig, axes = plt.subplots(1, len(refs), figsize=(3.6 * len(refs), 3.4), squeeze=False, sharey=True)
    order = np.argsort(hz)
    for ax, ref in zip(axes[0], refs):
        for law in laws:
            ax.plot(np.array(hz)[order] / 1e3, [_rms(by, (law, ref, rates[i], plant)) for i in order], "o-",
                    label=law)
        ax.set_yscale("log")
        ax.set_xlabel("control rate (kHz)")
        ax.set_title(ref, fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel(f"settled rms error, % of range (plant {plant})")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "compare_rms_vs_rate.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def reference_period(cfg) -> float:
    """One period of the reference (s), at most the settled part of the run."""
    from hemsmc.codegen.science import reference as R
    r, sim = cfg.reference, cfg.simulation
    if r.kind in ("sine", "triangle"):
        p = 1.0 / r.frequency if r.frequency else math.inf
    elif r.kind == "steps":
        p = len(r.levels) * r.dwell
    elif r.kind == "multisine":
        p = 1.0 / min(r.frequencies)
    else:
        t, _ = R.read_file(r.file)
        p = t[-1] + (t[-1] - t[-2])
    return min(p, sim.h * sim.steps - sim.settle_time)


def _traces(out, base_raw, spec, laws, refs, rate, plant) -> Path:
    from hemsmc.host.engines import NativeEngine
    from hemsmc.host.log import reference_range
    fig, axes = plt.subplots(1, len(refs), figsize=(3.8 * len(refs), 3.4), squeeze=False)
    for ax, ref in zip(axes[0], refs):
        for z, law in enumerate(laws):
            try:
                cfg = C.from_dict(spec.raw_of(base_raw, law, ref, rate, plant))
                _, log = NativeEngine().columns(cfg, "sampled")
            except Exception as exc:            # a run that fails here is in the table already
                ax.plot([], [], label=f"{law} (failed: {type(exc).__name__})")
                continue
            t = log["t"]
            keep = t >= t[-1] - reference_period(cfg)
            ax.plot(t[keep] * 1e3, 100 * (log["eps"] - log["eps_ref"])[keep] / reference_range(cfg), lw=0.6,
                    label=law, zorder=len(laws) - z)          # the first row on top
        ax.set_xlabel("t (ms)")
        ax.set_title(f"{ref} ({rate}, plant {plant})", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("eps - eps_d, % of range")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "compare_traces.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
