"""hemsmc sweep: spec validation, sample derivation, LocalCluster rows against serial runs, an
external scheduler losing a worker, resume after SIGINT. Samples run on a small variant of
configs/sampled_case1.toml (8 x 8 plant nodes, a fixed core quadrature, 0.05 s) to stay fast."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tomllib

from hemsmc.codegen import config as C
from hemsmc.codegen.config import ConfigError
from hemsmc.host.sweep import spec as S
from hemsmc.host.sweep.run import SweepRefused, read_results, run_sweep
from hemsmc.host.sweep.sample import run_sample
from helpers import ROOT
from tools import require_tool

BASE = ROOT / "configs" / "sampled_case1.toml"
SMALL = ["quadrature.n_Fc=8", "quadrature.n_EI=8", "firmware.n_Fc=4", "simulation.steps=500",
         "simulation.settle_time=0.02", "poling.cycles=1", "poling.frequency=20.0"]
SPEC = """
[sweep]
samples = {samples}
seed = 7
engine = "native"
scheme = "sampled"
law = "discrete"
metrics = ["max_rel_err_settled", "max_abs_inv_err_settled", "e_max_bound_held"]

[random."inverse.Fc_median_error"]
distribution = "uniform"
low = -0.05
high = 0.05

[random."inverse.sigma_I_error"]
distribution = "uniform"
low = -0.05
high = 0.05
"""
NOT_COMPARED = {"tables_s", "build_s", "run_s", "wall_s", "worker"}


def write_spec(tmp_path: Path, samples: int, text: str = SPEC, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text.format(samples=samples))
    return path


def base_raw():
    return C.to_dict(C.load(BASE, SMALL))


def env(tmp_path: Path) -> dict:
    root = str(ROOT.parent)
    return dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
                HEMSMC_CACHE=str(tmp_path / "cache"))


def sweep_cmd(spec: Path, out: Path, *extra: str) -> list[str]:
    sets = [a for s in SMALL for a in ("--set", s)]
    return [sys.executable, "-m", "hemsmc", "sweep", "--config", str(BASE), *sets, "--spec", str(spec),
            "--out", str(out), *extra]


def csv_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("text, words", [
    ("[sweep]\nsamples = 0\nseed = 1\nengine = 'native'\nscheme = 'sampled'\nlaw = 'discrete'\n"
     "metrics = ['rms_rel_err']\n[grid]\n'controller.e_max' = [0.5]\n", ["sweep.samples = 0", ">= 1"]),
    (SPEC.format(samples=4).replace('"uniform"\nlow = -0.05', '"cauchy"\nlow = -0.05', 1),
     ["random.inverse.Fc_median_error.distribution", "'uniform'"]),
    (SPEC.format(samples=4).replace("inverse.sigma_I_error", "densities.Fc_scales"),
     ["densities.Fc_scales", "numeric scalar"]),
    (SPEC.format(samples=4).replace("inverse.sigma_I_error", "dac.bits"), ["random.dac.bits", "grid"]),
    (SPEC.format(samples=4).replace("high = 0.05", "high = -0.06", 1), ["high = -0.06", "> low"]),
    (SPEC.format(samples=4).replace('"max_rel_err_settled"', '"speed"'), ["sweep.metrics", "'speed'"]),
    (SPEC.format(samples=3) + "[grid]\n'controller.lam' = [5.0, 10.0]\n", ["sweep.samples = 3", "grid size (2)"]),
], ids=["samples", "distribution", "list key", "int key", "range", "metric", "grid multiple"])
def test_bad_specs_are_named(words, text):
    with pytest.raises(ConfigError) as err:
        S.from_dict(tomllib.loads(text), base_raw())
    assert all(w in str(err.value) for w in words), str(err.value)
    assert "\n" not in str(err.value)


def test_bad_spec_on_the_command_line_is_one_line_and_writes_nothing(tmp_path):
    spec = write_spec(tmp_path, 0)
    r = subprocess.run(sweep_cmd(spec, tmp_path / "out"), capture_output=True, text=True, env=env(tmp_path))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "sweep.samples = 0" in r.stderr
    assert not (tmp_path / "out").exists()


def test_sample_values_depend_on_seed_and_index_only():
    raw = tomllib.loads(SPEC.format(samples=12) + "[grid]\n'controller.lam' = [5.0, 10.0]\n"
                                      "'dac.bits' = [8, 9]\n")
    spec = S.from_dict(raw, base_raw())
    more = spec.with_samples(40)
    values = [S.sample_values(spec, i) for i in range(8)]
    assert values == [S.sample_values(more, i) for i in range(8)]      # more samples: same first ones
    assert [(v["controller.lam"], v["dac.bits"]) for v in values[:4]] == [(5.0, 8), (5.0, 9), (10.0, 8), (10.0, 9)]
    draws = [v["inverse.Fc_median_error"] for v in values]
    assert len(set(draws)) == 8 and all(-0.05 <= d <= 0.05 for d in draws)
    reseeded = S.from_dict({**raw, "sweep": {**raw["sweep"], "seed": 8}}, base_raw())
    assert S.sample_values(reseeded, 3)["inverse.Fc_median_error"] != draws[3]
    # one key's draws do not move when another key is added
    fewer = S.from_dict({**raw, "random": {"inverse.Fc_median_error": raw["random"]["inverse.Fc_median_error"]}},
                        base_raw())
    assert S.sample_values(fewer, 5)["inverse.Fc_median_error"] == draws[5]


def test_local_cluster_rows_equal_serial_runs_and_a_changed_spec_is_refused(tmp_path, monkeypatch):
    require_tool("cc")
    monkeypatch.setenv("HEMSMC_CACHE", str(tmp_path / "cache"))
    spec_path, out = write_spec(tmp_path, 4), tmp_path / "out"
    counts = run_sweep(BASE, SMALL, spec_path, out, workers=2, report=True)
    assert counts == dict(ok=4, failed=0, ran=4)
    rows = read_results(out / "results.csv")
    assert sorted(rows) == [0, 1, 2, 3]
    assert len({r["worker"] for r in rows.values()}) == 2           # both workers ran samples
    spec = S.load(spec_path, base_raw())
    for i in (0, 3):
        serial = run_sample(base_raw(), spec, i, str(tmp_path / "cache"))
        assert serial["status"] == "ok"
        for c, v in rows[i].items():
            if c not in NOT_COMPARED:
                assert v == (repr(serial[c]) if isinstance(serial[c], float) else
                             ("true" if serial[c] is True else "false" if serial[c] is False else str(serial[c]))), c
    summary = (out / "summary.md").read_text()
    assert "4 of 4 samples, 4 ok" in summary and (out / "sweep_hist_max_rel_err_settled.png").exists()
    other = write_spec(tmp_path, 4, SPEC.replace("seed = 7", "seed = 8"), "other.toml")
    with pytest.raises(SweepRefused, match="another spec"):
        run_sweep(BASE, SMALL, other, out, workers=1)
    with pytest.raises(SweepRefused, match="another base config"):
        run_sweep(BASE, SMALL + ["controller.lam=5.0"], spec_path, out, workers=1)
    assert sorted(read_results(out / "results.csv")) == [0, 1, 2, 3]  # refused: nothing touched


def _wait_rows(path: Path, n: int, proc, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and len(csv_rows(path)) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"no {n} rows in {path} after {timeout} s")


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """`dask scheduler` and two `dask worker` processes on localhost (no nanny: a killed worker stays
    dead); always ended."""
    require_tool("cc")
    tmp = tmp_path_factory.mktemp("cluster")
    e, sched_file, procs = env(tmp), tmp / "scheduler.json", []
    dask = [sys.executable, "-m", "dask"]
    quiet = dict(env=e, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        procs.append(subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                       "--scheduler-file", str(sched_file)], **quiet))
        for _ in range(2):
            procs.append(subprocess.Popen([*dask, "worker", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                           "--host", "127.0.0.1", "--scheduler-file", str(sched_file)], **quiet))
        deadline, address = time.monotonic() + 30, None
        while address is None and time.monotonic() < deadline:
            try:
                address = json.loads(sched_file.read_text())["address"]
            except (FileNotFoundError, ValueError, KeyError):
                time.sleep(0.05)
        assert address, "the scheduler did not start"
        yield dict(address=address, env=e, workers=procs[1:])
    finally:
        _stop(procs)


def test_resume_after_sigint_runs_only_the_missing_samples(tmp_path, cluster):
    spec, out = write_spec(tmp_path, 4), tmp_path / "out"
    cmd = sweep_cmd(spec, out, "--scheduler", cluster["address"])
    first = subprocess.Popen(cmd, env=cluster["env"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_rows(out / "results.csv", 1, first)
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 130, err
    before = {r["sample"]: r for r in csv_rows(out / "results.csv")}
    assert 1 <= len(before) < 4
    second = subprocess.run(cmd, env=cluster["env"], capture_output=True, text=True, timeout=120)
    assert second.returncode == 0, second.stderr
    assert f"({len(before)} done, {4 - len(before)} to run)" in second.stderr
    after = csv_rows(out / "results.csv")
    assert sorted(int(r["sample"]) for r in after) == list(range(4))
    for r in after:                    # the rows of the first run are kept as they were
        if r["sample"] in before:
            assert r == before[r["sample"]]


def test_ctrl_c_on_a_local_cluster_is_one_line_with_the_rows_kept(tmp_path):
    """Ctrl-C at a terminal signals the whole process group: the LocalCluster's workers too."""
    require_tool("cc")
    spec, out = write_spec(tmp_path, 40), tmp_path / "out"
    proc = subprocess.Popen(sweep_cmd(spec, out, "--workers", "1"), env=env(tmp_path), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _wait_rows(out / "results.csv", 1, proc)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    kept = len(csv_rows(out / "results.csv"))
    assert proc.returncode == 130 and "Traceback" not in err and 1 <= kept < 40
    last = err.strip().splitlines()[-1]
    assert last == (f"hemsmc: interrupted; {kept} of 40 rows kept in {out / 'results.csv'}; the same command "
                    f"resumes with the {40 - kept} missing")


def test_only_a_closing_worker_s_failed_heartbeat_is_dropped_from_the_log():
    """The race behind a Ctrl-C's stray traceback: a worker closing sends its last heartbeat to a
    scheduler that already dropped it. That record goes; the same failure on a running worker, and
    any other record of a closing one, stay."""
    import logging
    from types import SimpleNamespace
    from distributed.core import Status
    from hemsmc.host.sweep.workers import _ShutdownHeartbeat

    def record(msg):
        return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, msg, None, None)
    heartbeat = "Failed to communicate with scheduler during heartbeat."
    worker = SimpleNamespace(status=Status.running)
    kept = _ShutdownHeartbeat(worker)
    assert kept.filter(record(heartbeat))
    worker.status = Status.closing
    assert not kept.filter(record(heartbeat))
    assert kept.filter(record("Unexpected exception during heartbeat. Closing worker."))
    from hemsmc.host.sweep.run import _client     # and the sweep's own workers have it
    client, cluster, _ = _client(None, 1)
    try:
        filters = client.run(lambda: [type(f).__name__ for f in logging.getLogger("distributed.worker").filters])
    finally:
        client.close()
        cluster.close()
    assert list(filters.values()) == [["_ShutdownHeartbeat"]]


def test_external_scheduler_survives_a_killed_worker(tmp_path, cluster):
    out = tmp_path / "out"
    sweep = subprocess.Popen(sweep_cmd(write_spec(tmp_path, 3), out, "--scheduler", cluster["address"]),
                             env=cluster["env"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        _wait_rows(out / "results.csv", 1, sweep)
        os.killpg(cluster["workers"][0].pid, signal.SIGKILL)      # one worker dies mid-sweep
        _, err = sweep.communicate(timeout=120)
    finally:
        _stop([sweep])
    assert sweep.returncode == 0, err
    rows = csv_rows(out / "results.csv")
    assert sorted(int(r["sample"]) for r in rows) == list(range(3))   # none missing, none twice
    assert all(r["status"] == "ok" for r in rows)


def test_a_sample_does_not_print_its_build_line(tmp_path, capfd):
    """Each sample builds its core (said by the sweep's own lines): the engine's build line, once a
    sample on every worker, was 199 lines of a 200-sample sweep."""
    require_tool("cc")
    spec = S.from_dict(tomllib.loads(SPEC.format(samples=3)), base_raw())
    rows = [run_sample(base_raw(), spec, i, str(tmp_path / "cache")) for i in range(3)]
    assert [r["status"] for r in rows] == ["ok"] * 3
    out, err = capfd.readouterr()
    assert "build" not in out + err


def test_an_invalid_combination_is_a_failed_row_not_an_error():
    spec = S.from_dict(tomllib.loads(SPEC.format(samples=4).replace("high = 0.05", "high = 20.0", 1)), base_raw())
    bad = [run_sample(base_raw(), spec, i) for i in range(4)
           if S.sample_values(spec, i)["inverse.Fc_median_error"] > 9.0]
    assert bad and all(r["status"] == "failed" and "inverse.Fc_median_error" in r["error"] and "<= 9" in r["error"]
                       for r in bad)


def test_sweep_figures_say_what_they_show_in_units():
    from hemsmc.host.sweep import report
    x = np.array([-0.04, -0.02, 0.0, 0.02, 0.04] * 2)
    err = np.linspace(0.01, 0.03, 10)
    held = np.array([1, 1, 0, 1, 1, 1, 0, 0, 1, 1], dtype=float)
    fig = report.scatter_figure(x, err, "inverse.Fc_median_error", "max_rel_err_settled", grid=True)
    ax = fig.axes[0]
    assert ax.get_ylabel() == "settled max relative error (%)" and ax.get_xlabel().endswith("(%)")
    samples = next(line for line in ax.lines if line.get_label() == "samples")
    np.testing.assert_allclose(samples.get_xdata(), 100 * x)
    np.testing.assert_allclose(samples.get_ydata(), 100 * err)
    assert "settled max relative error" in ax.get_title() and "inverse.Fc_median_error" in ax.get_title()
    # a yes/no metric: one bar per grid value, the share of samples where the bound held, in %
    fig = report.scatter_figure(x, held, "inverse.Fc_median_error", "e_max_bound_held", grid=True)
    ax = fig.axes[0]
    assert not ax.lines and len(ax.patches) == 5
    shares = [100 * held[x == v].mean() for v in np.unique(x)]
    assert [p.get_height() for p in ax.patches] == pytest.approx(shares)
    centers = [p.get_x() + p.get_width() / 2 for p in ax.patches]
    assert centers == pytest.approx(100 * np.unique(x))
    assert "%" in ax.get_ylabel() and ax.get_ylim()[1] >= 100 and "7 of 10 samples" in ax.get_title()
    fig = report.hist_figure(err * 0 + 2e-6, "max_abs_inv_err_settled")
    assert fig.axes[0].get_xlabel() == "settled max inversion error |e| (µε)"
    assert sum(p.get_height() for p in fig.axes[0].patches) == 10
    assert report.key_axis("controller.e_max") == ("controller.e_max", "1/s", 1.0)
    assert report.key_axis("densities.sigma_I")[1] == "V/m"
    import matplotlib.pyplot as plt
    plt.close("all")
