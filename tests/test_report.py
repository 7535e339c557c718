"""The experiment's report and the figures of a run: structure, links, titles, legends."""
import json
import re
import subprocess
import sys

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest

matplotlib.use("Agg")

from hemsmc.host.engines import ReferenceEngine  # noqa: E402
from hemsmc.host.experiment import CompareStep, FloorVariant, run_experiment  # noqa: E402
from hemsmc.host.sweep.run import read_results  # noqa: E402
from hemsmc.host.log import read_log, read_metrics  # noqa: E402
from hemsmc.host.plots import FIGURES, figures  # noqa: E402
from hemsmc.host.report import overview, readme  # noqa: E402
from hemsmc.host.report.text import bound_text, run_title  # noqa: E402
from hemsmc.host.run import run_to_dir  # noqa: E402
from helpers import CASE1, CASE2, ROOT, load  # noqa: E402

SHORT = ["simulation.steps=1100"]          # 0.11 s: past the settle time, short enough for a test
# the comparison section's spec: two laws (the PI's gain given, not tuned) on two references
COMPARE_SPEC = """
[laws.smc]
"controller.law" = "discrete"
[laws.pi]
"controller.law" = "pi"
"controller.ki" = 300.0
[references.sine]
"reference.frequency" = 10.0
[references.steps]
"reference.kind" = "steps"
"reference.levels" = [2.4e-4, 3.6e-4]
"reference.dwell" = 0.025
[rates."1 kHz"]
[plants.ideal]
"""


class CountingEngine(ReferenceEngine):
    """The numpy engine, noting in `events` when a run starts."""

    def __init__(self, events):
        self.events = events

    def execute(self, cfg, scheme, on_row, progress=None):
        self.events.append(f"RUN m={cfg.dac.bits} {scheme} {cfg.controller.law}")
        return super().execute(cfg, scheme, on_row, progress)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment") / "exp"
    spec = out.parent / "compare_spec.toml"
    spec.write_text(COMPARE_SPEC)
    events = []
    summary = run_experiment({"case1": CASE1}, out, CountingEngine(events), floor_bits=(6, 8),
                             overrides=SHORT, report=events.append,
                             compare=CompareStep(ROOT / "configs" / "sampled_case1.toml", spec, workers=1))
    return out, summary, events


def test_one_run_per_config_and_headings_before_their_runs(experiment):
    out, summary, events = experiment
    # the floor at the config's m is the first case's discrete run: referenced, not computed again
    assert not (out / "floor_m8").exists() and (out / "floor_m6").is_dir()
    assert [r["run"] for r in summary["floor"]] == ["floor_m6", "case1_sampled_discrete", "floor_m8_10kHz",
                                                   "floor_m16_10kHz", "floor_m16_25kHz"]
    fast, fast16, rate25 = summary["floor"][-3:]
    assert fast["control_rate_hz"] == pytest.approx(1e4) and fast["bits"] == 8
    assert fast16["control_rate_hz"] == pytest.approx(1e4) and fast16["bits"] == 16
    assert rate25["control_rate_hz"] == pytest.approx(2.5e4) and rate25["bits"] == 16
    runs = [e for e in events if e.startswith("RUN")]
    cal = summary["calibration"].values()
    assert len(runs) == len(summary["runs"]) - len(cal) + sum(len(c["iterations"]) for c in cal)
    heading = next(i for i, e in enumerate(events) if e.startswith("== floor m = 6"))
    assert events[heading + 1] == "RUN m=6 sampled discrete"
    assert "not computed again" in next(e for e in events if e.startswith("== floor m = 8"))
    # run and calibration lines give percentages as percentages
    assert all(re.search(r"max rel err settled \d+\.\d\d %", e) for e in events if "max rel err" in e)


def test_the_comparison_section_quotes_the_compare_run(experiment):
    out, summary, events = experiment
    comp = summary["compare"]
    rows = read_results(out / "compare" / "results.csv")
    assert comp["counts"] == dict(ok=4, failed=0, ran=4) and len(rows) == 4
    assert any(e.startswith("== comparison: sampled_case1 with spec") for e in events)
    [(title, header, table)] = comp["tables"]
    assert title == "1 kHz · plant ideal" and header == ["law", "sine", "steps"]
    by = {(r["law"], r["reference"]): r for r in rows.values()}
    for law, *cells in table:
        for ref, cell in zip(header[1:], cells):
            r = by[(law, ref)]
            assert cell == f"{100 * float(r['rms_range_err_settled']):.3f} / {100 * float(r['max_range_err_settled']):.3f}"
    # one rate: the SMC against the PI at the same rate, the ratio of their rms errors
    assert [s["reference"] for s in comp["against_pi"]] == ["sine", "steps"]
    for s in comp["against_pi"]:
        assert s["law"] == "smc" and s["rms"] == pytest.approx(float(by[("smc", s["reference"])]["rms_range_err_settled"]))
        assert s["ratio"] == pytest.approx(s["rms"] / float(by[("pi", s["reference"])]["rms_range_err_settled"]))
    md = (out / "summary.md").read_text()
    section = md[md.index('<a id="compare"></a>Against the baselines'):md.index('<a id="runs"></a>Runs')]
    assert "(compare/summary.md)" in section and (out / "compare" / "summary.md").exists()
    assert "| smc | " + " | ".join(table[0][1:]) + " |" in section
    for fig in comp["figures"]:
        assert f"(compare/{fig})" in section and (out / "compare" / fig).stat().st_size > 1000


def test_summary_reads_as_a_report(experiment):
    out, summary, _ = experiment
    md = (out / "summary.md").read_text()
    headings = re.findall(r"^## (?:<a id=\"[^\"]+\"></a>)?(.+)$", md, re.M)
    assert headings[:3] == ["Conclusion", "Results", "Overview"]
    anchors = set(re.findall(r'<a id="([^"]+)"></a>', md))
    links = re.findall(r"\]\(#([^)]+)\)", md)
    assert links and set(links) <= anchors
    for run in summary["runs"]:
        assert f"[{run}](#{run})" in md
        section = md.split(f'### <a id="{run}"></a>{run}')[1].split("\n### ")[0]
        assert [f"{run}/{f}" for f in FIGURES] == re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", section)
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert {overview.ERRORS, overview.FLOOR, overview.CALIBRATION} <= set(images)
    assert all((out / i).exists() for i in images)
    # the run table says where the inversion error leaves its bound
    for run, r in summary["runs"].items():
        row = next(line for line in md.splitlines() if line.startswith(f"| [{run}]"))
        assert ("exceeded" in row) == (r["inv_err_bound_ratio"] > 1)
    # one self-contained file for sharing: every image inlined
    html = (out / "summary.html").read_text()
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert len(srcs) == len(images) and all(s.startswith("data:image/png;base64,") for s in srcs)


def test_readme_tables_regenerate_from_the_output(experiment):
    out, summary, _ = experiment
    text = (out / "results.md").read_text()
    assert text == readme.tables(json.loads((out / "summary.json").read_text()), out.name)
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "results_table.py"), str(out)], capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stdout == text
    # every case run is a row, with its numbers; the floor runs are in the floor table
    rows = [line for line in text.splitlines() if line.startswith("| case")]
    assert len(rows) == 3
    law21 = summary["runs"]["case1_sampled_law21"]
    assert f"| case 1, sampled, law (21) | {100 * law21['max_rel_err_settled']:.2f} % |" in text
    assert re.search(r"^\| m = 6 \| 1 kHz \|", text, re.M)


def _suptitle(fig) -> str:
    return fig._suptitle.get_text() if fig._suptitle else ""


def test_every_figure_title_names_the_run(experiment):
    out, summary, _ = experiment
    for run in ("case1_sampled_law21", "floor_m6", "case1_paper"):
        m = read_metrics(out / run / "metrics.json")
        law = "law (21)" if m["law"] == "paper" else "discrete law"
        want = [f"case {run[4]}" if run.startswith("case") else "case 1", f"{m['scheme']} scheme", law,
                f"m = {m['dac_bits']}", "1 kHz control", f"e_max {m['e_max']:.5g}"]
        for name, fig in figures(read_log(out / run / "log.csv"), m):
            title = _suptitle(fig)
            assert all(w in title for w in want), (run, name, title)
            plt.close(fig)
    fig = overview.floor_figure(summary)
    assert all(w in _suptitle(fig) for w in ("case 1", "sampled scheme", "discrete law", "m = 6 … 16",
                                             "1 kHz, 10 kHz, 25 kHz control", "e_max"))
    for ax in overview.calibration_figure(summary).axes[:1]:
        assert all(w in ax.get_title() for w in ("paper scheme", "law (21)", "m = 8", "1 kHz control", "e_max"))


def test_a_title_names_only_what_the_run_recorded(tmp_path):
    """A stream run with no settled row (a dead sensor, say) records no tracking metrics: no law, m or
    e_max. Its titles leave those out and take the rate the target acknowledged, never "None" or "?"."""
    run_to_dir(load(CASE1, *SHORT), ReferenceEngine(), tmp_path, "sampled", figures=False, case="case1")
    m = read_metrics(tmp_path / "metrics.json")
    bare = dict(case="sampled_case1", real="float", core_n_Fc=m["core_n_Fc"], core_n_EI=m["core_n_EI"],
                engine="stream-qemu", scheme="sampled", reference="stream", rate_hz=1000.0)
    for name, fig in figures(read_log(tmp_path / "log.csv"), bare):
        title = _suptitle(fig)
        assert "None" not in title and "?" not in title, (name, title)
        assert title.startswith("sampled_case1 · sampled scheme · 1 kHz control\nstream-qemu (float core, "), title
        plt.close(fig)
    assert run_title(dict(scheme="sampled")) == "sampled scheme"


@pytest.mark.parametrize("law", ["pi", "feedforward", "pi_feedforward"])
def test_a_baseline_run_reports_no_sliding_mode_bound(tmp_path, capsys, law):
    """|b·e| <= e_max is what the sliding-mode laws assume: a baseline's run line, figures and report
    say nothing of it (a PI run read "bound EXCEEDED")."""
    from hemsmc.host import cli
    out = tmp_path / law
    status = cli.main(["simulate", "--config", str(ROOT / "configs" / "sampled_case1.toml"), "--scheme", "sampled",
                       "--set", f"controller.law={law}", "--set", "controller.ki=300", "--set", SHORT[0],
                       "--out", str(out), "--no-figures"])
    line = capsys.readouterr().out.splitlines()[0]
    assert status == 0 and "max|e| settled" in line and "e_max" not in line and "bound" not in line, line
    m = read_metrics(out / "metrics.json")
    assert m["law"] == law and m["inv_err_bound_ratio"] is not None   # the number stays in metrics.json
    fig = dict(figures(read_log(out / "log.csv"), m))["fig3_inversion_error.png"]
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    assert "inversion error e" in labels and not [t for t in labels if "e_max" in t or "bound" in t], labels
    plt.close("all")
    assert bound_text(m) == "" and bound_text(dict(m, law="discrete")).startswith("b·max|e| = ")


def _points_under_legends(fig) -> int:
    """Data points of any line of fig drawn inside any legend's box."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_legend().get_window_extent(renderer) for ax in fig.axes if ax.get_legend()]
    hidden = 0
    for ax in fig.axes:
        for line in ax.lines:
            xy = ax.transData.transform(np.asarray(line.get_xydata(), dtype=float))
            for box in boxes:
                hidden += int(np.sum((xy[:, 0] >= box.x0) & (xy[:, 0] <= box.x1)
                                     & (xy[:, 1] >= box.y0) & (xy[:, 1] <= box.y1)))
    return hidden


def test_legends_never_cover_data_where_tracking_is_lost(tmp_path):
    # case 2 with law (21) in the sampled loop: the strain leaves the reference at the peaks
    cfg = load(CASE2, "controller.e_max=1.8175")         # as the numpy calibration finds it
    run_to_dir(cfg, ReferenceEngine(), tmp_path, "sampled", figures=False, case="case2")
    log, m = read_log(tmp_path / "log.csv"), read_metrics(tmp_path / "metrics.json")
    figs = figures(log, m)
    assert sum(1 for _, f in figs for ax in f.axes if ax.get_legend()) >= 4
    for name, fig in figs:
        assert _points_under_legends(fig) == 0, name
    # the check sees data under a legend placed in the axes, where it used to be
    fig = figs[0][1]
    fig.axes[0].legend(loc="upper right")
    fig.axes[1].legend(loc="upper right")
    assert _points_under_legends(fig) > 0
    plt.close("all")


def test_run_figures_mark_settle_time_bound_and_dac_code(tmp_path):
    cfg = load(CASE1, "simulation.steps=1500", "controller.law=discrete", "dac.bits=6")
    run_to_dir(cfg, ReferenceEngine(), tmp_path, "sampled", figures=False, case="case1")
    log, m = read_log(tmp_path / "log.csv"), read_metrics(tmp_path / "metrics.json")
    figs = dict(figures(log, m))
    for name in ("fig1_strain.png", "fig3_inversion_error.png"):
        labels = [t.get_text() for ax in figs[name].axes if ax.get_legend() for t in ax.get_legend().get_texts()]
        assert any("settled from t = 0.1 s" in t for t in labels), name
    bound = [t.get_text() for t in figs["fig3_inversion_error.png"].axes[0].get_legend().get_texts()
             if "e_max/b" in t.get_text()][0]
    assert ("EXCEEDED" in bound) == (m["inv_err_bound_ratio"] > 1)
    field = figs["fig4_field.png"]
    assert any(ax.get_ylabel() == "DAC code" for ax in field.axes) or any(
        getattr(c, "get_ylabel", lambda: "")() == "DAC code" for ax in field.axes for c in ax.child_axes)
    plt.close("all")


class InterruptedEngine(ReferenceEngine):
    """The numpy engine, Ctrl-C after `rows` rows of its second run."""

    def __init__(self, rows):
        self.rows, self.runs = rows, 0

    def execute(self, cfg, scheme, on_row, progress=None):
        self.runs += 1
        if self.runs < 2:
            return super().execute(cfg, scheme, on_row, progress)

        def row(r):
            if self.rows == 0:
                raise KeyboardInterrupt
            self.rows -= 1
            on_row(r)
        return super().execute(cfg, scheme, row, progress)


def test_an_interrupted_experiment_names_its_partial_log_and_the_runs_done(tmp_path):
    out = tmp_path / "exp"
    with pytest.raises(KeyboardInterrupt) as exc:
        run_experiment({"case1": CASE1}, out, InterruptedEngine(100), floor_bits=(6,), overrides=SHORT,
                       report=lambda line: None)
    notes = exc.value.__notes__
    # the calibration's first run held: its second run is case 1's law (21) run, cut after 100 rows
    assert notes == [f"partial log: {out / 'case1_sampled_law21' / 'log.csv'} (100 of 1100 rows)",
                     f"no report written; runs finished in {out}: case1_paper"]
    assert not (out / "summary.md").exists()


def test_the_experiment_without_dask_runs_the_paper_part_and_says_the_comparison_needs_the_sweep_extra(
        tmp_path, monkeypatch):
    for name in ("dask", "dask.distributed", "distributed"):
        monkeypatch.setitem(sys.modules, name, None)        # import raises ImportError, as when not installed
    out = tmp_path / "exp"
    spec = tmp_path / "compare_spec.toml"
    spec.write_text(COMPARE_SPEC)
    events = []
    summary = run_experiment({"case1": CASE1}, out, ReferenceEngine(), overrides=SHORT, report=events.append,
                             floor=[FloorVariant("m = 6", "floor_m6", dict(dac=dict(bits=6)))],
                             compare=CompareStep(ROOT / "configs" / "sampled_case1.toml", spec, workers=1))
    skipped = [e for e in events if "comparison" in e]
    assert skipped == ["== comparison skipped: it runs on dask, the [sweep] extra: pip install 'hemsmc[sweep]'"]
    assert "compare" not in summary and not (out / "compare").exists()
    assert {"case1_paper", "case1_sampled_law21", "case1_sampled_discrete", "floor_m6"} <= set(summary["runs"])
    assert (out / "summary.md").exists() and (out / "results.md").exists()


def _marked(line) -> bool:
    return line.get_marker() not in (None, "", "None", " ")


def test_floor_figure_marks_every_series_and_leaves_the_width_to_the_plot(experiment):
    _, summary, _ = experiment
    fig = overview.floor_figure(summary)
    fig.canvas.draw()
    ax = fig.axes[0]
    fast = [r for r in summary["floor"] if 5e3 < r["control_rate_hz"] < 2e4]
    assert [r["bits"] for r in fast] == [8, 16]        # the 10 kHz rows: the widest and m = 16
    assert [r["bits"] for r in summary["floor"] if r["control_rate_hz"] > 2e4] == [16]   # and 25 kHz
    lines = {line.get_label(): line for line in ax.lines}
    for label, line in lines.items():
        assert _marked(line), label                    # a single point without a marker draws nothing
    lo, hi = ax.get_ylim()
    for label, key in (("measured max |ε − εd| (settled) (10 kHz)", "max_abs_err_settled"),
                       ("predicted floor: ½ DAC level + ½ period of motion (10 kHz)", "floor"),
                       ("½ period of reference motion (10 kHz)", "half_period_motion")):
        x, y = lines[label].get_data()
        assert list(x) == [r["bits"] for r in fast]
        assert list(y) == pytest.approx([r[key] * 1e6 for r in fast]) and all(lo < v < hi for v in y)
    # the legend sits below the plot, not beside it: the axes keep most of the width
    legend = fig.legends[0].get_window_extent()
    box = ax.get_window_extent()
    assert box.width > 0.8 * fig.bbox.width and legend.y1 <= box.y0
    plt.close(fig)


def test_calibration_verdicts_do_not_cover_the_markers(experiment):
    _, summary, _ = experiment
    fig = overview.calibration_figure(summary)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax, c in zip(fig.axes, summary["calibration"].values()):
        words = [t.get_text().split("\n")[-1] for t in ax.get_xticklabels()]
        assert words == ["held" if it["held"] else "exceeded" for it in c["iterations"]]
        texts = [t.get_window_extent(renderer) for t in ax.texts + ax.get_xticklabels()]
        for line in ax.lines:
            for px, py in ax.transData.transform(np.asarray(line.get_xydata(), dtype=float)):
                assert not any(b.x0 <= px <= b.x1 and b.y0 <= py <= b.y1 for b in texts)
    plt.close(fig)


def test_the_report_says_what_made_it_and_what_it_found(experiment):
    import datetime

    import hemsmc
    from hemsmc.codegen.config import load as load_config
    out, summary, _ = experiment
    md, html = (out / "summary.md").read_text(), (out / "summary.html").read_text()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    today = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    stamp = md.splitlines()[2]
    assert stamp.startswith(f"hemsmc {hemsmc.__version__} · ") and today in stamp
    if head.returncode == 0:                   # run from a checkout: its commit
        assert f"commit {head.stdout.strip()}" in stamp
    assert f"case 1 config {load_config(CASE1, SHORT).hash()[:12]}" in stamp and stamp in html
    # the conclusion in words, from the numbers of the runs
    conclusion = md.split('<a id="conclusion"></a>Conclusion')[1].split("\n## ")[0]
    runs = summary["runs"]
    for name in ("case1_sampled_law21", "case1_sampled_discrete"):
        r = runs[name]
        said = f"{'law (21)' if r['law'] == 'paper' else 'discrete law'} ({100 * r['max_rel_err_settled']:.2f} %"
        assert said in conclusion
    best = min(("case1_sampled_law21", "case1_sampled_discrete"), key=lambda n: runs[n]["max_rel_err_settled"])
    assert f"tracks best with the {'law (21)' if runs[best]['law'] == 'paper' else 'discrete law'}" in conclusion
    ratios = [f["ratio_to_floor"] for f in summary["floor"]]
    assert f"{min(ratios):.2f} to {max(ratios):.2f} times the predicted floor" in conclusion
    # one file to mail: no link to a file it does not hold; those files are named as beside it
    hrefs = re.findall(r'href="([^"]*)"', html)
    assert hrefs and all(h.startswith("#") for h in hrefs)
    assert "<code>case1_paper/log.csv</code>" in html
    assert not re.findall(r'src="(?!data:)', html)


def test_experiment_into_an_experiment_of_other_bits_is_refused(experiment, capsys):
    """The fixture ran run_experiment itself (no manifest): its run directories and report are known
    by their names, and stay as they were."""
    from hemsmc.host import cli
    out, _, _ = experiment
    before = sorted(p.name for p in out.iterdir())
    status = cli.main(["experiment", "--engine", "numpy", "--bits", "7", "--case", f"case1={CASE1}",
                       "--set", SHORT[0], "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "floor_m16_10kHz" in err and "--force" in err
    assert sorted(p.name for p in out.iterdir()) == before
