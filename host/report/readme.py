"""The results tables README quotes, regenerated from an experiment's summary.json.

``hemsmc experiment`` writes them to DIR/results.md; ``python3 bench/results_table.py DIR ...``
prints them for one or more experiment directories (one per engine). The numbers come only from
summary.json, so README and code cannot drift: regenerate and paste.
"""
from __future__ import annotations

import json
from pathlib import Path

from .summary import md_table
from .text import case_label, law_label, percent, rate_label, ratio_text, sci


def _run_label(name: str, r: dict, cal: dict) -> str:
    case = case_label(r["case"])
    if r["scheme"] == "paper":
        c = cal.get(r["case"])
        if c and len(c["iterations"]) > 1:
            return f"{case}, paper scheme, e_max calibrated {c['e_max']:.5g} ({len(c['iterations'])} runs)"
        return f"{case}, paper scheme, e_max {r['e_max']:.5g}"
    return f"{case}, sampled, {law_label(r['law'])}"


def _note(r: dict, cal: dict) -> str:
    notes = []
    ratio = r.get("inv_err_bound_ratio")
    if ratio is not None and ratio > 1:
        notes.append(f"bound exceeded: b·max|e| = {ratio_text(ratio)} e_max")
    c = cal.get(r["case"])
    if r["scheme"] == "paper" and c and not c["converged"]:
        notes.append("calibration did not converge")
    return "; ".join(notes)


def tables(summary: dict, out_name: str = "DIR") -> str:
    """README's results section for one experiment directory: the runs table and the floor table."""
    engine = summary.get("engine", "?")
    runs, cal = summary["runs"], summary["calibration"]
    main = {n: r for n, r in runs.items() if r.get("part") != "floor"}
    cores = sorted({f"{case_label(r['case'])}: {r['real']} {r['core_n_Fc']} × {r['core_n_EI']} nodes"
                    for r in main.values() if r.get("core_n_Fc") is not None})
    lines = [f"`hemsmc experiment --engine {engine} --out {out_name}` "
             f"(inverse model: {'; '.join(cores) if cores else 'n/a'}):", ""]
    lines += md_table(["run", "max rel err (settled)", "rms rel err", "max |e| (settled)", "b·max|e| / e_max",
                       "note"],
                      [[_run_label(n, r, cal), percent(r["max_rel_err_settled"]), percent(r["rms_rel_err"]),
                        sci(r["max_abs_inv_err_settled"]),
                        "n/a" if r.get("inv_err_bound_ratio") is None else ratio_text(r["inv_err_bound_ratio"]),
                        _note(r, cal)] for n, r in main.items()])
    floor = summary["floor"]
    if floor:
        first = floor[0]
        lines += ["", f"Floor ({engine}; {case_label(first['case'])}, sampled loop, discrete law): "
                      f"max |ε − εd| (settled) against half a DAC level + half a period of reference motion:", ""]
        lines += md_table(["variant", "control", "max |ε − εd| (settled)", "predicted floor", "ratio",
                           "max rel err (settled)"],
                          [[f["label"], rate_label(f["control_rate_hz"]), sci(f["max_abs_err_settled"]),
                            sci(f["floor"]), f"{f['ratio_to_floor']:.2f}", percent(f["max_rel_err_settled"])]
                           for f in floor])
    return "\n".join(lines) + "\n"


def out_label(directory: Path) -> str:
    """The --out of the command line shown: the directory as given when relative, else its name."""
    directory = Path(directory)
    return directory.name if directory.is_absolute() else directory.as_posix()


def tables_of(directory: Path) -> str:
    """tables() of an experiment directory's summary.json."""
    directory = Path(directory)
    return tables(json.loads((directory / "summary.json").read_text()), out_label(directory))
