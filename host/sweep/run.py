"""Run a sweep on dask.distributed: samples out to workers, rows into DIR/results.csv as they finish.

* No scheduler address: a LocalCluster of N worker processes (one thread each; default: the
  cores). With one: that cluster (``dask scheduler`` + ``dask worker`` processes, anywhere the
  workers can import hemsmc). Workers build the native engine themselves (the config travels,
  not the binary), each in its own build cache (HEMSMC_CACHE of the worker).
* A worker that dies mid-sample: the scheduler gives the sample to another worker (Dask's
  allowed-failures); a sample that keeps killing workers is recorded as failed.
* DIR/sweep.json holds the spec and the base config. A rerun on the same DIR skips the samples
  already in results.csv (resume; --samples may extend the sweep), and refuses a DIR of another
  spec or base config unless forced (the old results are then kept as results.previous.csv).
"""
from __future__ import annotations

import csv
import json
import os
import signal
import sys
import time
import uuid
from pathlib import Path

from hemsmc.codegen import config as C
from hemsmc.codegen.config import ConfigError

from ..signals import Terminated, handled
from . import spec as S
from .sample import columns, run_sample


# what a sweep writes into its DIR (host/outdir.py: a resumed sweep keeps them)
SWEEP_OUTPUTS = ("sweep.json", "results.csv", "results.previous.csv", "summary.md", "sweep_*.png")


class SweepRefused(ConfigError):
    """DIR holds a sweep of another spec or base config."""


def prepare(base_path, overrides, spec_path, out: Path, samples: int | None, force: bool, load_spec=None,
            plant: C.Config | None = None):
    """Validate every input against DIR; returns (base_raw, spec, done rows, lay_out). Nothing is
    written here: lay_out() writes sweep.json (and moves or cleans results.csv) once the sweep is
    about to run. `load_spec(path, base_raw)` reads another kind of spec (hemsmc compare's). `plant`:
    the plant config (--plant), recorded in sweep.json (a DIR of another plant is refused too)."""
    base = C.load(base_path, overrides)
    base_raw = C.to_dict(base)
    spec = (load_spec or S.load)(spec_path, base_raw).with_samples(samples)
    state = dict(spec=spec.to_dict(), spec_fingerprint=spec.fingerprint(), base_config=base_raw,
                 base_config_hash=base.hash(), columns=columns(spec), samples=spec.samples)
    if plant is not None:
        state.update(plant_config=C.to_dict(plant), plant_config_hash=plant.hash())
    out = Path(out)
    meta, results = out / "sweep.json", out / "results.csv"
    done, same = {}, True
    if meta.exists():
        old = json.loads(meta.read_text())
        if old.get("spec_fingerprint") != state["spec_fingerprint"]:
            same, what = False, f"spec (spec {old.get('spec_fingerprint', '?')[:12]})"
        elif old.get("base_config_hash") != state["base_config_hash"]:
            same, what = False, f"base config (config {old.get('base_config_hash', '?')[:12]})"
        elif old.get("plant_config_hash") != state.get("plant_config_hash"):
            same, what = False, f"plant config (--plant: {(old.get('plant_config_hash') or 'none')[:12]})"
        if not same and not force:
            raise SweepRefused(f"--out {out}: holds a sweep of another {what}; use another --out, or --force "
                               f"to start over (results.csv kept as results.previous.csv)")
        if same and results.exists():
            done = read_results(results, state["columns"])

    def lay_out() -> None:
        out.mkdir(parents=True, exist_ok=True)
        if results.exists():
            if same:                  # drop a row cut short by a hard stop; keep every whole one
                _rewrite(results, state["columns"], done.values())
            else:
                os.replace(results, out / "results.previous.csv")
        tmp = meta.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(state, indent=2) + "\n")
        os.replace(tmp, meta)

    return base_raw, spec, done, lay_out


def read_results(path: Path, cols: list[str] | None = None) -> dict[int, dict]:
    """Whole rows of results.csv by sample (a later row of a sample replaces an earlier one)."""
    rows = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if cols is not None and reader.fieldnames != cols:
            raise SweepRefused(f"{path}: its columns are not this sweep's; use --force to start over")
        for r in reader:
            if None in r or any(v is None for v in r.values()) or not r["sample"].isdigit():
                continue
            rows[int(r["sample"])] = r
    return rows


def _rewrite(path: Path, cols: list[str], rows) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _cell(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


class ResultsWriter:
    """Appends one row per finished sample, flushed at once."""

    def __init__(self, path: Path, cols: list[str]):
        new = not path.exists()
        self.file = open(path, "a", newline="", buffering=1)
        self.writer = csv.DictWriter(self.file, cols, lineterminator="\n")
        self.cols = cols
        if new:
            self.writer.writeheader()

    def write(self, row: dict) -> None:
        self.writer.writerow({c: _cell(row.get(c, "")) for c in self.cols})
        self.file.flush()

    def close(self) -> None:
        self.file.close()


DASK_MISSING = "sweeps and comparisons run on dask, the [sweep] extra: pip install 'hemsmc[sweep]'"


def has_dask() -> bool:
    """Whether dask.distributed imports."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


def require_dask() -> None:
    """ConfigError in one line when dask is not installed."""
    if not has_dask():
        raise ConfigError(DASK_MISSING)


def _client(scheduler: str | None, workers: int | None):
    require_dask()
    from dask.distributed import Client, LocalCluster
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
            return client, None, client.dashboard_link
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    try:
        import bokeh  # noqa: F401  (the dashboard needs it)
        dashboard = ":0"
    except ImportError:
        dashboard = None
    # SIGINT ignored while the cluster starts: its worker processes inherit that, so Ctrl-C reaches this
    # process only, which closes the cluster and the workers with it (no traceback from each)
    with handled(signal.SIGINT, signal.SIG_IGN):
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=dashboard, silence_logs=40)
        client = Client(cluster)
    from .workers import QuietShutdown
    client.register_plugin(QuietShutdown())
    return client, cluster, client.dashboard_link if dashboard else "not served (pip install bokeh)"


def run_sweep(base_path, overrides, spec_path, out, scheduler: str | None = None, workers: int | None = None,
              samples: int | None = None, force: bool = False, report: bool = True, stream=None,
              plant: C.Config | None = None) -> dict:
    """Run the missing samples of a sweep into `out`; returns counts. KeyboardInterrupt stops it with
    every finished row on disk. `plant`: the plant config (--plant); each sample's keys apply to it too."""
    stream = stream or sys.stderr
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be >= 1")
    require_dask()
    out = Path(out)
    base_raw, spec, done, lay_out = prepare(base_path, overrides, spec_path, out, samples, force, plant=plant)
    pending = [i for i in range(spec.samples) if i not in done]
    print(f"sweep: {spec.samples} samples ({len(done)} done, {len(pending)} to run), engine {spec.engine}, "
          f"scheme {spec.scheme}, law {spec.law} -> {out / 'results.csv'}", file=stream)
    counts = dict(ok=sum(r["status"] == "ok" for r in done.values()),
                  failed=sum(r["status"] != "ok" for r in done.values()), ran=0)
    if pending:
        try:
            _distribute(base_raw, spec, pending, out, scheduler, workers, counts, stream, lay_out,
                        plant_raw=C.to_dict(plant) if plant is not None else None)
        except (KeyboardInterrupt, Terminated) as exc:
            kept = len(read_results(out / "results.csv")) if (out / "results.csv").exists() else 0
            exc.add_note(f"{kept} of {spec.samples} rows kept in {out / 'results.csv'}; the same command "
                         f"resumes with the {spec.samples - kept} missing")
            raise
    else:
        lay_out()
    if report:
        from .report import write_report
        write_report(out)
        figures = len(list(out.glob("sweep_*.png")))
        print(f"sweep: wrote {out / 'summary.md'}" + (f" and {figures} figures" if figures else ""), file=stream)
    return counts


def _distribute(base_raw, spec, pending, out, scheduler, workers, counts, stream, lay_out, given=None,
                plant_raw: dict | None = None) -> None:
    """The pending samples on the cluster (`given`: a (client, dashboard) already open, kept open;
    `plant_raw`: the plant config, --plant)."""
    from dask.distributed import as_completed
    from tqdm import tqdm
    client, cluster, writer = None, None, None
    try:
        if given is not None:
            (mine, dashboard), client = given, None
        else:
            client, cluster, dashboard = _client(scheduler, workers)
            mine = client
        lay_out()
        writer = ResultsWriter(out / "results.csv", columns(spec))
        n_workers = len(mine.scheduler_info()["workers"])
        print(f"sweep: {n_workers} worker(s) at {mine.scheduler.address}; dashboard {dashboard}", file=stream)
        run = uuid.uuid4().hex[:8]
        futures = {mine.submit(run_sample, base_raw, spec, i, plant_raw=plant_raw, key=f"hemsmc-sample-{i}-{run}",
                               retries=0): i for i in pending}
        bar = tqdm(total=len(pending), unit="sample", desc="sweep", file=stream, disable=None,
                   dynamic_ncols=True)
        start = time.perf_counter()
        for fut in as_completed(futures):
            index = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:        # e.g. KilledWorker: the sample killed every worker it met
                row = dict(sample=index, **spec.values(index), status="failed",
                           error=f"{type(exc).__name__}: {' '.join(str(exc).split())}")
            writer.write(row)
            counts["ok" if row["status"] == "ok" else "failed"] += 1
            counts["ran"] += 1
            running = min(len(futures) - counts["ran"], n_workers)
            bar.set_postfix(ok=counts["ok"], failed=counts["failed"], running=running, refresh=False)
            bar.update(1)
        bar.close()
        rate = counts["ran"] / max(time.perf_counter() - start, 1e-9)
        print(f"sweep: {counts['ran']} samples run ({rate * 60:.1f}/min), {counts['ok']} ok, "
              f"{counts['failed']} failed in all", file=stream)
    finally:
        if writer is not None:
            writer.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
