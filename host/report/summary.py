"""The experiment's report: what made it (version, commit, date, config hashes) and its conclusion
in words, then the results table, then the overview figures, the calibration, the
floor study, and every run's figures under its own heading. One document, two renderings:
Markdown (summary.md, figures linked) and self-contained HTML (summary.html, figures inlined)."""
from __future__ import annotations

import base64
import html as _html
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..plots import CAPTIONS, FIGURES
from .text import bound_text, ratio_text, case_label, law_label, percent, rate_label, run_title, sci

_INLINE = re.compile(r"\[([^\]]+)\]\(([^)]+)\)|`([^`]+)`|\*\*([^*]+)\*\*")


@dataclass
class Doc:
    """A small document: headings (with anchors), paragraphs, lists, tables, images."""
    title: str
    blocks: list = field(default_factory=list)

    def h(self, level: int, text: str, anchor: str | None = None):
        self.blocks.append(("h", level, text, anchor))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def ul(self, items: list[str]):
        self.blocks.append(("ul", items))

    def table(self, header: list[str], rows: list[list[str]]):
        self.blocks.append(("table", header, rows))

    def img(self, src: str, alt: str):
        self.blocks.append(("img", src, alt))

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            if b[0] == "h":
                anchor = f'<a id="{b[3]}"></a>' if b[3] else ""
                out += [f"{'#' * b[1]} {anchor}{b[2]}", ""]
            elif b[0] == "p":
                out += [b[1], ""]
            elif b[0] == "ul":
                out += [f"- {item}" for item in b[1]] + [""]
            elif b[0] == "table":
                out += md_table(b[1], b[2]) + [""]
            elif b[0] == "img":
                out += [f"![{b[2]}]({b[1]})", ""]
        return "\n".join(out)

    def html(self, base: Path) -> str:
        """Self-contained HTML: images read from `base` and inlined as data URIs."""
        body = [f"<h1>{_inline(self.title)}</h1>"]
        for b in self.blocks:
            if b[0] == "h":
                anchor = f' id="{b[3]}"' if b[3] else ""
                body.append(f"<h{b[1]}{anchor}>{_inline(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                body.append(f"<p>{_inline(b[1])}</p>")
            elif b[0] == "ul":
                body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
            elif b[0] == "table":
                head = "".join(f"<th>{_inline(c)}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif b[0] == "img":
                path = Path(base) / b[1]
                if not path.exists():          # not drawn: named, never a link to nothing
                    body.append(f"<p>{_html.escape(b[2])}: <code>{_html.escape(b[1])}</code> (not drawn)</p>")
                    continue
                src = "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()
                body.append(f'<figure><img src="{src}" alt="{_html.escape(b[2])}">'
                            f"<figcaption>{_html.escape(b[2])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
                 "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #bbb;padding:2px 6px}"
                 "img{max-width:100%}figure{margin:0.5em 0}figcaption{font-size:85%;color:#555}")
        return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{_html.escape(self.title)}"
                f"</title><style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table, its lines; a '|' in a cell is escaped."""
    def row(cells):
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"
    return [row(header), "|" + "---|" * len(header)] + [row(r) for r in rows]


def _inline(text: str) -> str:
    """The Markdown inline subset the report uses ([text](href), `code`, **bold**) as HTML."""
    out, pos = [], 0
    for m in _INLINE.finditer(text):
        out.append(_html.escape(text[pos:m.start()]))
        if m.group(1) is not None:
            href = m.group(2)
            if href.startswith("#"):
                out.append(f'<a href="{_html.escape(href)}">{_html.escape(m.group(1))}</a>')
            else:          # a file beside the report, not in this one file: named, not linked
                out.append(f"<code>{_html.escape(href)}</code>")
        elif m.group(3) is not None:
            out.append(f"<code>{_html.escape(m.group(3))}</code>")
        else:
            out.append(f"<b>{_html.escape(m.group(4))}</b>")
        pos = m.end()
    out.append(_html.escape(text[pos:]))
    return "".join(out)


def _bound_cell(r: dict) -> str:
    ratio = r.get("inv_err_bound_ratio")
    if ratio is None:
        return "held" if r.get("e_max_bound_held") else "**not held**"
    return ratio_text(ratio) if ratio <= 1 else f"**{ratio_text(ratio)}: exceeded**"


def _core(r: dict) -> str:
    if r.get("real") is None:
        return ""
    nodes = f" {r['core_n_Fc']} × {r['core_n_EI']}" if r.get("core_n_Fc") is not None else ""
    return f"{r['real']}{nodes}"


def provenance(config_hashes: dict[str, str]) -> dict:
    """What made a report: the tool's version, the commit of the checkout it ran from (None when
    installed from a package), the date (UTC) and each case's config hash."""
    import datetime
    import subprocess

    from hemsmc import __version__
    root = Path(__file__).resolve().parents[2]
    commit = None
    try:
        r = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel", "HEAD"], capture_output=True,
                           text=True, timeout=10)
        top, head = (r.stdout.split() + ["", ""])[:2]
        if r.returncode == 0 and Path(top).resolve() == root:
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            commit = head + (" (with local changes)" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return dict(version=__version__, commit=commit,
                date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                config_hashes=dict(config_hashes))


def provenance_line(p: dict) -> str:
    parts = [f"hemsmc {p['version']}", f"commit {p['commit']}" if p.get("commit") else "not run from a checkout",
             p["date"]]
    hashes = ", ".join(f"{case_label(c)} config {h[:12]}" for c, h in p.get("config_hashes", {}).items())
    return " · ".join(parts) + (f" · {hashes}" if hashes else "")


def conclusion(summary: dict) -> list[str]:
    """The experiment in a few sentences: per case, which law holds the inversion-error bound in the
    sampled loop (and at what error), the calibrated paper scheme; then the floor study against its
    prediction."""
    runs, floor, cal = summary["runs"], summary["floor"], summary["calibration"]
    out = []
    for case in summary.get("cases", {}):
        sampled = [(n, r) for n, r in runs.items() if r.get("case") == case and r.get("part") != "floor"
                   and r.get("scheme") == "sampled"]
        held = [f"{law_label(r['law'])} ({percent(r['max_rel_err_settled'])}, b·max|e| = "
                f"{ratio_text(r['inv_err_bound_ratio'])} e_max)" for _, r in sampled
                if r.get("inv_err_bound_ratio") is not None and r["inv_err_bound_ratio"] <= 1]
        lost = [f"{law_label(r['law'])} ({percent(r['max_rel_err_settled'])}, b·max|e| = "
                f"{ratio_text(r['inv_err_bound_ratio'])} e_max)" for _, r in sampled
                if r.get("inv_err_bound_ratio") is not None and r["inv_err_bound_ratio"] > 1]
        text = f"{case_label(case).capitalize()}, sampled loop: "
        text += (f"{' and '.join(held)} {'holds' if len(held) == 1 else 'hold'} the bound" if held
                 else "no law holds the bound")
        if lost:
            text += f"; {' and '.join(lost)} {'exceeds' if len(lost) == 1 else 'exceed'} it"
        if len(sampled) > 1:
            best = min((r for _, r in sampled), key=lambda r: r["max_rel_err_settled"])
            text += f"; it tracks best with the {law_label(best['law'])}"
        c, paper = cal.get(case), runs.get(f"{case}_paper")
        if c and paper:
            text += (f". Paper scheme: e_max calibrated to {c['e_max']:.5g} in {len(c['iterations'])} run(s)"
                     f"{'' if c['converged'] else ' (not converged)'}, {percent(paper['max_rel_err_settled'])}")
        out.append(text + ".")
    if floor:
        ratios = [f["ratio_to_floor"] for f in floor]
        worst = max(floor, key=lambda f: f["ratio_to_floor"])
        out.append(f"DAC floor: the settled error is {min(ratios):.2f} to {max(ratios):.2f} times the predicted "
                   f"floor (half a DAC level + half a period of motion) over {len(floor)} variants; farthest "
                   f"at {worst['label']} ({worst['ratio_to_floor']:.2f}×).")
    return out


def document(summary: dict, out: Path) -> Doc:
    runs, floor, cal = summary["runs"], summary["floor"], summary["calibration"]
    engine = summary.get("engine", "?")
    doc = Doc(f"hemsmc experiment — {engine} engine")
    if summary.get("provenance"):
        doc.p(provenance_line(summary["provenance"]))
    cases = ", ".join(f"{c} = `{p}`" for c, p in summary.get("cases", {}).items())
    doc.p(f"The paper's closed-loop experiment: {cases}. Each case runs in the paper's implicit scheme with "
          f"e_max calibrated by the paper's procedure, then in the causal sampled loop (what firmware runs) "
          f"with law (21) and with the discrete law; the floor study repeats the first case's discrete run "
          f"for other DAC widths. Errors are |ε − εd| / |εd|; *settled* means after the settle time. "
          f"b·max|e| / e_max compares the inversion error with the bound the law assumes (above 1: the "
          f"bound is exceeded). Every run name links to its figures below.")

    doc.h(2, "Conclusion", "conclusion")
    doc.ul(conclusion(summary))

    doc.h(2, "Results", "results")
    header = ["run", "case", "scheme", "law", "m", "control", "e_max", "max rel err (settled)", "rms rel err",
              "max |e| (settled)", "b·max|e| / e_max", "core (real, nodes)", "wall s"]
    doc.table(header, [[f"[{name}](#{name})", case_label(r["case"]), r["scheme"], law_label(r["law"]),
                        str(r["dac_bits"]), rate_label(r["control_rate_hz"]), f"{r['e_max']:.5g}",
                        percent(r["max_rel_err_settled"]), percent(r["rms_rel_err"]),
                        sci(r["max_abs_inv_err_settled"]), _bound_cell(r), _core(r), f"{r['wall_s']:.2f}"]
                       for name, r in runs.items()])

    drawn = summary.get("overview", {})
    if drawn:
        doc.h(2, "Overview", "overview")
        if "errors" in drawn:
            doc.img(drawn["errors"], "max and rms relative error of every run, side by side")
        if "floor" in drawn:
            doc.img(drawn["floor"], "the floor study: max |ε − εd| (settled) against m, with the predicted floor")
        if "calibration" in drawn:
            doc.img(drawn["calibration"], "the e_max calibration: e_max used and b·max|e| measured, run by run")

    if cal:
        doc.h(2, "e_max calibration (paper scheme)", "calibration")
        items = []
        for case, c in cal.items():
            steps = ", ".join(f"{it['e_max']:.5g} → {it['measured_b_max_e']:.5g} "
                              f"({'held' if it['held'] else 'exceeded'}, {percent(it['max_rel_err_settled'])})"
                              for it in c["iterations"])
            state = "" if c["converged"] else " — **not converged**"
            items.append(f"{case_label(case)}: e_max = {c['e_max']:.5g} after {len(c['iterations'])} run(s)"
                         f"{state}; e_max used → b·max|e| measured (max rel err settled): {steps}")
        doc.ul(items)

    if floor:
        doc.h(2, "DAC floor (sampled loop, discrete law)", "floor")
        doc.p("max |ε − εd| (settled) against the predicted floor: half a DAC level (in strain) plus half a "
              "period of reference motion. A row whose run is another row of this report links to it.")
        doc.table(["variant", "run", "m", "control", "max |ε − εd| (settled)", "half DAC level",
                   "half period of motion", "predicted floor", "ratio", "max rel err (settled)", "rms rel err"],
                  [[r["label"], f"[{r['run']}](#{r['run']})", str(r["bits"]), rate_label(r["control_rate_hz"]),
                    sci(r["max_abs_err_settled"]), sci(r["half_level"]), sci(r["half_period_motion"]),
                    sci(r["floor"]), f"{r['ratio_to_floor']:.2f}", percent(r["max_rel_err_settled"]),
                    percent(r["rms_rel_err"])] for r in floor])

    comp = summary.get("compare")
    if comp:
        doc.h(2, "Against the baselines", "compare")
        doc.p(f"`hemsmc compare --config {comp['base']} --spec {comp['spec']}` (native runs; the PI gains tuned "
              f"by `hemsmc tune` on the base reference, robust to the loop's gain ±30 %). Settled tracking "
              f"error in % of the reference's range, **rms / max**; a loop that did not hold is flagged. "
              f"The full report: [{comp['dir']}/summary.md]({comp['dir']}/summary.md); a lab's bar, a PI at "
              f"20 kHz, on an unloaded stack and a loaded stage, against every law held and ramped "
              f"(`dac.shape`), is `configs/compare_case1.toml`.")
        for title, header, rows in comp["tables"]:
            doc.p(f"*{title}*")
            doc.table(header, rows)
        if comp["against_pi"]:
            doc.table(["plant", "reference", f"best hemsmc law ({comp['lowest_rate']})", "its rms %",
                       f"tuned PI rms % ({comp['highest_rate']})", "ratio"],
                      [[s["plant"], s["reference"], s["law"], f"{100 * s['rms']:.3f}", f"{100 * s['pi_rms']:.3f}",
                        f"{s['ratio']:.2f}"] for s in comp["against_pi"]])
        for fig in comp["figures"]:
            doc.img(f"{comp['dir']}/{fig}", fig.removesuffix(".png").replace("_", " "))

    doc.h(2, "Runs", "runs")
    for name, r in runs.items():
        doc.h(3, name, name)
        also = [f["label"] for f in floor if f["run"] == name]
        text = run_title(r).replace("\n", " · ") + "." + (f" {bound_text(r)}." if bound_text(r) else "")
        if also:
            text += f" Also the floor study's row {', '.join(also)}."
        doc.p(text + f" Files beside the report: [log.csv]({name}/log.csv), [metrics.json]({name}/metrics.json).")
        for fig, caption in zip(FIGURES, CAPTIONS):
            if (Path(out) / name / fig).exists():
                doc.img(f"{name}/{fig}", f"{name}: {caption}")
    return doc
