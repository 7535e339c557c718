"""Compare controllers (``hemsmc compare``): laws x references x control rates x plants, on the sweep
machinery (Dask, results.csv as samples finish, resume on the same DIR), then a report with the table
first.

    [compare]
    tune = ["pi", "pi_feedforward"]          # rows whose PI gains hemsmc tune picks (see below)

    [laws.smc]                               # rows: a name and the config keys it sets
    "controller.law" = "discrete"
    [laws.pi]
    "controller.law" = "pi"

    [references."sine 10 Hz"]                # columns
    "reference.frequency" = 10.0
    [references.steps]
    "reference.kind" = "steps"
    "reference.levels" = [2.4e-4, 3.6e-4]
    "reference.dwell" = 0.05

    [rates."10 kHz"]                         # control rates (or any other keys)
    "simulation.h" = 2e-5
    [plants.ideal]                           # plant options (or any other keys); may be empty

A sample's config is the base, then its rate's, plant's, reference's and law's keys, in that order
(setting reference.kind replaces the base's reference). A tuned row is tuned once per rate and
plant, on the base config's reference, as a lab tunes its servo once for its stage: every reference
then runs with the same gains. The tunes run first, on the same cluster, into DIR/tune/ (kept: a
rerun reuses a tune of the same config). A rerun on DIR runs the combinations missing or failed.
"""
from __future__ import annotations

import hashlib
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from hemsmc.codegen import config as C
from hemsmc.codegen.config import ConfigError

from ..signals import Terminated

KEYS = ("law", "reference", "rate", "plant")
SECTIONS = {"law": "laws", "reference": "references", "rate": "rates", "plant": "plants"}
METRICS = ("rms_range_err_settled", "max_range_err_settled", "max_rel_err_settled", "field_rms", "code_activity",
           "saturated_fraction", "loop_status")


@dataclass(frozen=True)
class CompareSpec:
    laws: dict
    references: dict
    rates: dict
    plants: dict
    tune: tuple
    tuned: dict = field(default_factory=dict)     # "rate|plant|law" -> {"controller.kp": ..., "controller.ki": ...}
    engine: str = "native"
    scheme: str = "sampled"
    metrics: tuple = METRICS
    keys: tuple = KEYS

    @property
    def axes(self) -> tuple:
        return tuple(getattr(self, SECTIONS[k]) for k in KEYS)

    @property
    def samples(self) -> int:
        n = 1
        for a in self.axes:
            n *= len(a)
        return n

    def values(self, index: int) -> dict:
        """The names of sample `index`: law slowest, plant fastest."""
        out, rest = {}, index
        for key, axis in reversed(list(zip(KEYS, self.axes))):
            names = list(axis)
            out[key] = names[rest % len(names)]
            rest //= len(names)
        return {k: out[k] for k in KEYS}

    def raw_of(self, base_raw: dict, law: str, reference: str | None, rate: str, plant: str) -> dict:
        raw = json.loads(json.dumps(base_raw))
        parts = [("rates", rate), ("plants", plant)] + ([("references", reference)] if reference else []) + \
            [("laws", law)]
        for section, name in parts:
            for dotted, value in getattr(self, section)[name].items():
                sec, _, key = dotted.partition(".")
                C.set_key(raw, sec, key, value, f"{section}.{name!r}.{dotted!r}")
        for dotted, value in self.tuned.get(tune_key(rate, plant, law), {}).items():
            sec, _, key = dotted.partition(".")
            raw[sec][key] = value
        return raw

    def config(self, base_raw: dict, index: int):
        v = self.values(index)
        return v, C.from_dict(self.raw_of(base_raw, v["law"], v["reference"], v["rate"], v["plant"]))

    def to_dict(self) -> dict:
        return dict(compare=dict(tune=list(self.tune)), laws=self.laws, references=self.references, rates=self.rates,
                    plants=self.plants, tuned=self.tuned)

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def with_samples(self, n: int | None) -> "CompareSpec":
        if n is not None and n != self.samples:
            raise ConfigError(f"--samples {n}: a comparison runs every combination ({self.samples})")
        return self


def tune_key(rate: str, plant: str, law: str) -> str:
    return f"{rate}|{plant}|{law}"


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "x"


def from_dict(raw: dict, base_raw: dict) -> CompareSpec:
    for key in raw:
        if key not in ("compare", *SECTIONS.values()):
            raise ConfigError(f"{key}: unknown section of the compare spec; allowed: compare, "
                              f"{', '.join(SECTIONS.values())}")
    axes = {}
    for section in SECTIONS.values():
        table = raw.get(section)
        if not isinstance(table, dict) or not table:
            raise ConfigError(f"[{section}]: missing or empty; give at least one [{section}.NAME] table of "
                              f"\"section.key\" = value")
        for name, keys in table.items():
            if not isinstance(keys, dict):
                raise ConfigError(f"{section}.{name} = {keys!r}: must be a table of \"section.key\" = value")
            for dotted in keys:
                if dotted.count(".") != 1:
                    raise ConfigError(f"{section}.{name!r}.{dotted!r}: must be a config key section.key")
        axes[section] = {name: dict(keys) for name, keys in table.items()}
    comp = raw.get("compare", {})
    if not isinstance(comp, dict) or set(comp) - {"tune"}:
        raise ConfigError(f"[compare]: {comp!r}: takes tune = [law names] only")
    tune = comp.get("tune", [])
    if not isinstance(tune, list):
        raise ConfigError(f"compare.tune = {tune!r}: must be a list of [laws] names")
    for name in tune:
        if name not in axes["laws"]:
            raise ConfigError(f"compare.tune: {name!r} is not a [laws] name; laws: {', '.join(axes['laws'])}")
    spec = CompareSpec(axes["laws"], axes["references"], axes["rates"], axes["plants"], tuple(tune))
    for index in range(spec.samples):               # every combination a valid config, before anything runs
        v = spec.values(index)
        C.from_dict(spec.raw_of(base_raw, v["law"], v["reference"], v["rate"], v["plant"]))
    for name in tune:
        law = C.from_dict(spec.raw_of(base_raw, name, None, *list(zip(spec.rates, spec.plants))[0])).controller.law
        if law not in ("pi", "pi_feedforward"):
            raise ConfigError(f"compare.tune: {name!r} has controller.law = {law!r}; hemsmc tune tunes pi and "
                              f"pi_feedforward")
    return spec


def load(path, base_raw: dict) -> CompareSpec:
    return from_dict(C.read_toml(C.resolve(path, "--spec"), "--spec"), base_raw)


def tune_cell(raw: dict, law: str, out: str, cache: str | None = None, plant_raw: dict | None = None) -> dict:
    """One tune on a worker; a tune already in `out` of the same config (and plant config) is reused."""
    from hemsmc.host.engines import PlantSpec
    from hemsmc.host.tune import tune
    cfg = C.from_dict(raw)
    plant = PlantSpec(C.from_dict(plant_raw), "plant") if plant_raw is not None else None
    old = finished_tune(out, raw, plant_raw)
    if old is not None:
        return old
    return tune(cfg, law, Path(out), cache=Path(cache) if cache else None, log=lambda s: None, plant=plant)


def finished_tune(out, raw: dict, plant_raw: dict | None = None) -> dict | None:
    """The report of a tune in `out` of the same config (and plant config), which a rerun reuses; None
    for none (a tune cut short writes none)."""
    report_path = Path(out) / "tune_report.json"
    if not report_path.exists():
        return None
    old = json.loads(report_path.read_text())
    if old.get("base_config_hash") == C.from_dict(raw).hash() and \
            old.get("plant_config_hash") == (C.from_dict(plant_raw).hash() if plant_raw is not None else None):
        return old
    return None


def run_compare(base_path, overrides, spec_path, out, scheduler=None, workers=None, force=False,
                stream=None, plant_config: C.Config | None = None) -> dict:
    """Tune, run every combination, write the report; returns the sweep's counts. `plant_config`: the plant
    config (--plant); every combination's keys apply to it as to the base."""
    from . import run as R
    stream = stream or sys.stderr
    out = Path(out)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be >= 1")
    R.require_dask()
    base_raw = C.to_dict(C.load(base_path, overrides))
    spec = load(spec_path, base_raw)
    plant_raw = C.to_dict(plant_config) if plant_config is not None else None
    from hemsmc.host.inputs import check_out_dir
    check_out_dir(out)
    client, cluster, dashboard = R._client(scheduler, workers)
    cells = [(rate, plant, law) for rate in spec.rates for plant in spec.plants for law in spec.tune]
    first = spec                                    # before the tuned gains: the tunes' own configs

    def tune_args(rate, plant, law):
        """A tune's config, directory and plant config."""
        return (first.raw_of(base_raw, law, None, rate, plant), str(out / "tune" / slug(f"{rate}-{plant}-{law}")),
                first.raw_of(plant_raw, law, None, rate, plant) if plant_raw else None)
    try:
        tuned = {}
        if cells:
            print(f"compare: {len(cells)} tune(s) first (rate x plant x tuned law) -> {out / 'tune'}", file=stream)
            futures = []
            for cell in cells:
                raw, tune_dir, cell_plant = tune_args(*cell)
                futures.append(client.submit(tune_cell, raw, C.from_dict(raw).controller.law, tune_dir, pure=False,
                                             plant_raw=cell_plant))
            for (rate, plant, law), fut in zip(cells, futures):
                rep = fut.result()
                if not rep["found"]:
                    raise ConfigError(f"compare.tune: {law!r} at rate {rate!r}, plant {plant!r}: no gains held "
                                      f"the robustness constraint ({out / 'tune'})")
                tuned[tune_key(rate, plant, law)] = {"controller.kp": rep["kp"], "controller.ki": rep["ki"]}
                print(f"compare: tuned {law} at {rate}, {plant}: kp {rep['kp']:.4g}, ki {rep['ki']:.4g} 1/s "
                      f"({100 * rep['rms_range_err_settled']:.3f} % rms on the base reference)", file=stream)
        spec = CompareSpec(spec.laws, spec.references, spec.rates, spec.plants, spec.tune, tuned)
        _, spec, done, lay_out = R.prepare(base_path, overrides, spec_path, out, None, force,
                                           load_spec=lambda path, raw: spec, plant=plant_config)
        # a rerun runs what is missing and what failed (a run the machine's load cut short, say)
        done = {i: r for i, r in done.items() if r["status"] == "ok"}
        pending = [i for i in range(spec.samples) if i not in done]
        print(f"compare: {spec.samples} runs ({len(done)} done, {len(pending)} to run) -> {out / 'results.csv'}",
              file=stream)
        counts = dict(ok=len(done), failed=0, ran=0)
        if pending:
            R._distribute(base_raw, spec, pending, out, scheduler, workers, counts, stream, lay_out,
                          given=(client, dashboard), plant_raw=plant_raw)
        else:
            lay_out()
    except (KeyboardInterrupt, Terminated) as exc:
        tunes = sum(finished_tune(d, raw, p) is not None for raw, d, p in (tune_args(*c) for c in cells))
        runs = len(R.read_results(out / "results.csv")) if (out / "results.csv").exists() else 0
        exc.add_note(f"kept: {tunes} of {len(cells)} tunes in {out / 'tune'}, {runs} of {first.samples} runs in "
                     f"{out / 'results.csv'}; the same command reuses them and runs the rest")
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    from .compare_report import write_compare_report
    write_compare_report(out, base_raw, spec)
    print(f"compare: wrote {out / 'summary.md'} and figures", file=stream)
    return counts
