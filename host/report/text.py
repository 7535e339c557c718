"""How a run is named and summed up in words: figure titles, run lines, percentages.

One place for the wording, so a figure, a terminal line and the summary say the same thing.
"""
from __future__ import annotations

from hemsmc.codegen.science.control import BASELINE_LAWS


def percent(x: float | None, digits: int = 2) -> str:
    """A ratio as a percentage: 1.195 -> '119.50 %'."""
    return "n/a" if x is None else f"{100 * x:.{digits}f} %"


def law_label(law: str | None) -> str:
    """'discrete' -> 'discrete law'; nothing for a run that recorded no law."""
    if not law:
        return ""
    return {"paper": "law (21)", "discrete": "discrete law", "pi": "PI(D)", "feedforward": "inverse feedforward",
            "pi_feedforward": "inverse feedforward + PI(D)"}.get(law, f"law {law}")


def rate_label(hz: float | None) -> str:
    """Control rate: 1000 -> '1 kHz', 500 -> '500 Hz'."""
    if hz is None:
        return "n/a"
    return f"{hz / 1000:.4g} kHz" if hz >= 1000 else f"{hz:.4g} Hz"


def case_label(case: str | None) -> str:
    """'case1' -> 'case 1'; other names as they are."""
    if case and case.startswith("case") and case[4:].isdigit():
        return f"case {case[4:]}"
    return case or ""


def core_label(m: dict) -> str:
    """'float core, 12 x 33 nodes' from the real type and node counts a run recorded."""
    if m.get("real") is None:
        return ""
    nodes = (f", {m['core_n_Fc']} x {m['core_n_EI']} nodes" if m.get("core_n_Fc") is not None else "")
    return f"{m['real']} {'core' if m.get('engine') != 'numpy' else 'inverse'}{nodes}"


def plant_label(m: dict) -> str:
    """'plant plant_case1_stack ≠ model' for a run whose plant config (--plant) is not the controller's
    model; nothing for a run without one, or one whose plant is the model."""
    if not m.get("plant") or m.get("plant_is_model"):
        return ""
    return f"plant {m['plant']} ≠ model"


def _run_parts(m: dict) -> tuple[str, list[str]]:
    """The case and [scheme, law, m, control rate] of a run, each only as far as the run recorded it (a
    stream run without a settled row has no tracking metrics: its rate is the one the target took)."""
    rate = m.get("control_rate_hz", m.get("rate_hz"))
    return case_label(m.get("case")), [
        f"{m['scheme']} scheme" if m.get("scheme") else "", law_label(m.get("law")),
        f"m = {m['dac_bits']}" if m.get("dac_bits") is not None else "",
        f"{rate_label(rate)} control" if rate else ""]


def run_title(m: dict) -> str:
    """Figure title of a run: case, scheme, law, m, control rate, e_max, and who computed it; a part the
    run did not record is left out."""
    if not m:
        return ""
    case, parts = _run_parts(m)
    parts = [case, *parts]
    if m.get("e_max") is not None:
        parts.append(f"e_max {m['e_max']:.5g}")
    who = " · ".join(p for p in (m.get("engine", "") + (f" ({core_label(m)})" if core_label(m) else ""),
                                 plant_label(m)) if p)
    return " · ".join(p for p in parts if p) + ("\n" + who if who else "")


def ratio_text(ratio: float) -> str:
    """b·max|e| / e_max to two decimals, more where two would hide which side of 1 it is."""
    return f"{ratio:.2f}" if abs(ratio - 1.0) >= 0.005 or ratio == 1.0 else f"{ratio:.4f}"


def bound_applies(m: dict) -> bool:
    """Whether the run's law assumes |b·e| <= e_max: the sliding-mode laws do, a baseline (PI, the
    inverse as feedforward, both) does not."""
    return m.get("law") not in BASELINE_LAWS


def bound_text(m: dict) -> str:
    """The inversion-error bound in words: held, or by how much it is exceeded; nothing for a baseline."""
    if not bound_applies(m):
        return ""
    ratio = m.get("inv_err_bound_ratio")
    if ratio is None:
        return "bound held" if m.get("e_max_bound_held") else "bound NOT held"
    if ratio <= 1.0:
        return f"b·max|e| = {ratio_text(ratio)} e_max, bound held"
    return f"b·max|e| = {ratio_text(ratio)} e_max, bound EXCEEDED"


def range_error_text(m: dict) -> str:
    """'settled error 0.07 % rms / 0.26 % max of range, ' (the field's units), or nothing for an old
    metrics.json without them."""
    if m.get("rms_range_err_settled") is None:
        return ""
    return (f"settled error {percent(m['rms_range_err_settled'])} rms / {percent(m['max_range_err_settled'])} max "
            f"of range, code activity {m['code_activity']:.3g}/period, ")


def run_line(m: dict) -> str:
    """One line of a finished run for the terminal."""
    case, parts = _run_parts(m)
    head = " · ".join(p for p in (case, m.get("engine"), *parts, core_label(m), plant_label(m)) if p)
    bound = f" ({bound_text(m)})" if bound_text(m) else ""
    return (f"{head}: max rel err settled {percent(m['max_rel_err_settled'])}, rms {percent(m['rms_rel_err'])}, "
            f"{range_error_text(m)}"
            f"max|e| settled {m['max_abs_inv_err_settled']:.3g}{bound}, "
            f"{m.get('control_updates')} updates in {m['wall_s']:.2f} s")


def realtime_line(m: dict) -> str:
    """The real-time facts of a stream run: periods, how it ended, what was missed, the update's cost."""
    parts = [f"{m.get('periods')} of {m.get('periods_wanted')} periods ({m.get('ended_by')})",
             f"{m.get('overruns')} overruns", f"{m.get('reference_underruns')} reference underruns",
             f"{m.get('telemetry_lost')} telemetry rows lost"]
    if m.get("update_instructions_max") is not None:
        parts.append(f"update at most {m['update_instructions_max']:.0f} instructions")
        if m.get("icount_shift") is not None and m.get("period_instructions"):
            parts.append(f"{m['period_instructions']:.0f} a period (QEMU: {2 ** m['icount_shift']} ns an instruction)")
    elif m.get("update_us_max") is not None:
        parts.append(f"update at most {m['update_us_max']:.1f} µs")
    return "real time: " + ", ".join(parts)


def sci(x: float | None) -> str:
    """Three significant digits, short exponent: 1.54e-06 -> '1.54e-6'."""
    if x is None:
        return "n/a"
    text = f"{x:.3g}"
    mantissa, sep, exp = text.partition("e")
    return f"{mantissa}e{int(exp)}" if sep else text


# metrics of metrics.json on an axis: (what, unit, factor from the stored value)
METRIC_AXES = {
    "max_rel_err": ("max relative error", "%", 100.0),
    "max_rel_err_settled": ("settled max relative error", "%", 100.0),
    "rms_rel_err": ("rms relative error", "%", 100.0),
    "max_abs_inv_err": ("max inversion error |e|", "µε", 1e6),
    "max_abs_inv_err_settled": ("settled max inversion error |e|", "µε", 1e6),
    "max_abs_err_settled": ("settled max |ε − εd|", "µε", 1e6),
    "e_max_bound_held": ("e_max bound held", "% of samples", 100.0),
    "inv_err_bound_ratio": ("b·max|e| / e_max", "", 1.0),
    "control_updates": ("control updates", "", 1.0),
    "inverse_evaluations": ("inverse evaluations", "", 1.0),
    "fixed_point_iterations": ("fixed-point iterations", "", 1.0),
    "fixed_point_cycles": ("fixed-point cycles", "", 1.0),
    "fixed_point_cap_hits": ("fixed-point iteration cap hits", "", 1.0),
    "fixed_point_max_residual_kept": ("largest fixed-point residual kept", "µε", 1e6),
    "core_n_Fc": ("core Fc nodes", "", 1.0),
}


def metric_axis(name: str) -> tuple[str, str, float]:
    """(what, unit, factor) of a metric; a name not listed as it is."""
    return METRIC_AXES.get(name, (name, "", 1.0))


def axis_text(what: str, unit: str) -> str:
    return f"{what} ({unit})" if unit else what
