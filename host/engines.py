"""Engines: who computes the closed loop of a run.

* ``numpy``  — the reference controller and plant (codegen).
* ``native`` — the generated C, host-compiled: its own plant and core in one batch process
  (target ``sim``), given the whole reference on a pipe up front and answering one fixed-size
  record per control period, read in bulk (no framing, no lockstep).
* a controller on a link (HIL, host/hil.py) — the firmware's core; the plant is the numpy reference.

Each has ``name`` and ``execute(cfg, scheme, on_row, progress) -> RunStats`` (a dict per row), and
``plant``: a :class:`PlantSpec` (--plant: the plant is not the controller's model) or None (the plant
is cfg's). The native engine also has ``execute_blocks(cfg, scheme, on_block, progress)``: the same
rows as blocks of numpy columns, as its records arrive (host/log.py ``LogWriter.write_block``), no
Python object per row.
"""
from __future__ import annotations

import os
import select
import struct
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hemsmc.codegen.config import Config, ConfigError, dac_field
from hemsmc.codegen.science.output import period_codes, ramps, step_codes
from hemsmc.codegen.science.plant import PlantConstants
from hemsmc.codegen.science.control import ReferenceController
from hemsmc.codegen.science.simulate import (LOG_COLUMNS, Plant, RunStats, paper_refused, reference_strain,
                                     reference_strains, run)

from .link import protocol as P
from .link import wire as W
from .log import Held
from .build import build
from .progress import phase
from .link.session import LinkError, TargetLost, explain_failure
from .link.transport import stop_process

_NUMPY = {"u8": "u1", "u16": "<u2", "u32": "<u4", "f64": "<f8"}


@dataclass(frozen=True)
class PlantSpec:
    """A plant config (--plant, --plant-set), as loaded: the plant's side of a run (Config.with_plant)."""
    config: Config
    name: str                 # for titles: the file's stem

    def metrics(self, cfg: Config) -> dict:
        """What a run's metrics.json records of its plant."""
        return dict(plant=self.name, plant_config_hash=self.config.hash(),
                    plant_is_model=plant_of(cfg, self).hash() == cfg.hash())


def plant_spec(plant: PlantSpec | Config | None) -> PlantSpec | None:
    """A plant given as a PlantSpec, or as a bare plant Config (named "plant"), as a PlantSpec."""
    return PlantSpec(plant, "plant") if isinstance(plant, Config) else plant


def plant_of(cfg: Config, plant: PlantSpec | None) -> Config:
    """The config of the plant a run of cfg steps: cfg itself, or cfg with the plant config's sections."""
    return cfg if plant is None else cfg.with_plant(plant.config)


def batch_dtype(period: int) -> np.dtype:
    """One record of firmware/boards/host/sim_batch.c: a control period (its layout: wire.BATCH_RECORD)."""
    return np.dtype([(name, _NUMPY[kind]) for name, kind in W.BATCH_RECORD]
                    + [(name, "<f8", (period,)) for name in W.BATCH_STEPS])


class ReferenceEngine:
    name = "numpy"
    plant: PlantSpec | None = None

    def __init__(self, plant: PlantSpec | None = None):
        self.plant = plant

    def prepare(self, cfg: Config) -> None:
        """Work done before the run is timed (nothing for numpy)."""

    def execute(self, cfg: Config, scheme: str, on_row, progress=None) -> RunStats:
        plant = Plant(plant_of(cfg, self.plant)) if self.plant else None
        return run(cfg, ReferenceController(cfg), on_row, scheme=scheme, plant=plant, progress=progress)

    def core_info(self, cfg: Config) -> dict:
        """Real type and node counts of the inverse model that computed the control."""
        from hemsmc.codegen.science.model import inverse_model
        nodes = inverse_model(cfg).nodes
        return dict(real="double", core_n_Fc=int(nodes.Fc_axis.size), core_n_EI=int(nodes.EI_axis.size))


def built(cfg: Config, target: str, cache: Path | None, label: str, last=None, plant: PlantSpec | None = None):
    """build() of cfg for target (its simulated plant the plant config's, given one), said as a phase;
    `last` (the previous result) is reused for the same configs."""
    pcfg = plant_of(cfg, plant) if plant else None
    key = ((cfg.hash(), pcfg.hash()) if pcfg else cfg.hash(), cfg.firmware.vplant_accuracy)   # out of the hash
    if last is not None and last[0] == key:
        return last
    with phase(f"{label}: generate and compile the {target} build (cached by config hash)"):
        return key, build(cfg, target, cache, plant=pcfg)


def core_info_of(report: dict) -> dict:
    """Real type and node counts of a generated core, from its report."""
    return dict(real=report["real"], core_n_Fc=report["n_Fc"], core_n_EI=report["n_EI"])


class NativeEngine:
    name = "native"
    plant: PlantSpec | None = None

    def __init__(self, cache: Path | None = None, plant: PlantSpec | None = None):
        self.cache = cache
        self.plant = plant
        self._built = None

    def prepare(self, cfg: Config) -> Path:
        """Generate and compile (cached by hash): not part of the timed run. The last build is kept,
        so the run itself does not even check the build cache again."""
        self._built = built(cfg, "sim", self.cache, self.name, self._built, self.plant)
        return self._built[1].binary

    def command(self, cfg: Config) -> list[str]:
        """The batch process's command line (prepared first): the binary and the tables file it loads."""
        self.prepare(cfg)
        return self._built[1].command()

    def core_info(self, cfg: Config) -> dict:
        return core_info_of(self._built[1].report)

    def periods(self, cfg: Config, scheme: str):
        """Run the batch process; yields arrays of period records (batch_dtype) as they arrive."""
        if scheme == "paper" and PlantConstants.of(plant_of(cfg, self.plant)).dynamic:
            raise ConfigError(paper_refused(plant_of(cfg, self.plant)))
        command = self.command(cfg)         # the build kept from run_to_dir's prepare
        sim, n = cfg.simulation, cfg.simulation.control_period
        count = sim.steps // n
        t_update = (np.arange(count) * n + (1 if scheme == "paper" else 0)) * sim.h
        refs = np.array([reference_strain(cfg, t) for t in t_update.tolist()], dtype="<f8")
        data = struct.pack("<BdI", 0 if scheme == "paper" else 1, reference_strain(cfg, 0.0)[0], count)
        data += refs.tobytes()
        dtype = batch_dtype(n)
        proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, start_new_session=True)
        feeder = threading.Thread(target=_feed, args=(proc.stdin, data), daemon=True)
        feeder.start()
        wait = cfg.link.timeout * (cfg.link.retries + 1)
        buf, done = b"", 0
        try:
            fd = proc.stdout.fileno()
            while done < count:
                if not select.select([fd], [], [], wait)[0]:
                    raise TargetLost(f"no answer from the native process for {wait:g} s "
                                     f"(link.timeout x (link.retries + 1))")
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    try:
                        proc.wait(timeout=2.0)
                    except subprocess.TimeoutExpired:
                        pass
                    raise TargetLost(f"native process ended after {done} of {count} periods")
                buf += chunk
                whole = len(buf) // dtype.itemsize
                if whole:
                    rec = np.frombuffer(buf[:whole * dtype.itemsize], dtype=dtype)
                    buf = buf[whole * dtype.itemsize:]
                    ok = rec["status"] == 0
                    if not ok.all():
                        yield rec[:int(np.argmin(ok))]
                        raise LinkError(f"target error: {P.ERRORS[3]}")
                    done += whole
                    yield rec
        except TargetLost as exc:
            raise explain_failure(exc, proc) from exc
        finally:
            stop_process(proc)
            feeder.join(timeout=1.0)
            for f in (proc.stdin, proc.stdout, proc.stderr):
                f.close()

    def execute(self, cfg: Config, scheme: str, on_row, progress=None) -> RunStats:
        stats, h, n = RunStats(), cfg.simulation.h, cfg.simulation.control_period
        k, last = 0, None
        for rec in self.periods(cfg, scheme):
            _account(stats, rec, cfg)
            for code, field, u, s, eps, eps_mat in zip(*(rec[c].tolist() for c in
                                                         ("code", "field", "u", "s", "eps", "eps_mat"))):
                codes = period_codes(cfg, last, code)
                last = code
                for i in range(n):
                    t = (k + i + 1) * h
                    E = float(dac_field(cfg, codes[i])) if ramps(cfg) else field
                    on_row(dict(t=t, eps_ref=reference_strain(cfg, t)[0], eps=eps[i], E=E, dac_code=codes[i],
                                u=u, inv_err=eps_mat[i] - u, s=s))
                k += n
            if progress:
                progress(k, cfg.simulation.steps)
        return stats

    def blocks(self, cfg: Config, scheme: str, stats: RunStats):
        """The run's log rows as they arrive, in blocks: dicts of LOG_COLUMNS, numpy arrays (the
        control columns E, dac_code, u, s Held once per period); `stats` counts the periods."""
        h, n = cfg.simulation.h, cfg.simulation.control_period
        k, last = 0, None
        for rec in self.periods(cfg, scheme):
            _account(stats, rec, cfg)
            t = np.arange(k + 1, k + rec.size * n + 1) * h
            k += rec.size * n
            if ramps(cfg):                  # the codes the plant stepped through (output.period_codes)
                code = step_codes(cfg, rec["code"], last)
                E, code = dac_field(cfg, code.astype(float)), code
            else:
                E, code = Held(rec["field"], n), Held(rec["code"], n)
            last = int(rec["code"][-1]) if rec.size else last
            yield dict(t=t, eps_ref=reference_strains(cfg, t), eps=rec["eps"].ravel(), E=E,
                       dac_code=code, u=Held(rec["u"], n),
                       inv_err=(rec["eps_mat"] - rec["u"][:, None]).ravel(), s=Held(rec["s"], n))

    def execute_blocks(self, cfg: Config, scheme: str, on_block, progress=None) -> RunStats:
        """execute's rows, a block at a time (on_block(dict of columns)): what log.csv is written from."""
        stats, done = RunStats(), 0
        for block in self.blocks(cfg, scheme, stats):
            on_block(block)
            done += block["t"].size
            if progress:
                progress(done, cfg.simulation.steps)
        return stats

    def columns(self, cfg: Config, scheme: str) -> tuple[RunStats, dict]:
        """The whole run as log columns (LOG_COLUMNS, float arrays): the same numbers as execute's
        rows, without a Python object per row."""
        stats = RunStats()
        blocks = list(self.blocks(cfg, scheme, stats))
        cols = {c: np.concatenate([b[c].expand() if isinstance(b[c], Held) else b[c] for b in blocks])
                for c in LOG_COLUMNS}
        return stats, {c: v.astype(float) for c, v in cols.items()}


def _feed(pipe, data: bytes) -> None:
    try:
        pipe.write(data)
        pipe.flush()
    except (BrokenPipeError, ValueError, OSError):
        pass                                # the process ended early: its exit status says why


def _account(stats: RunStats, rec: np.ndarray, cfg: Config) -> None:
    stats.control_updates += rec.size
    stats.inverse_evaluations += int(rec["evaluations"].sum())
    stats.update_cost += rec["micros"].tolist()
    stats.fixed_point_iterations += int(rec["iterations"].sum())
    stats.fixed_point_cycles += int(rec["cycle"].sum())
    stats.fixed_point_cap_hits += int(rec["cap"].sum())
    kept = rec["residual_kept"][rec["residual_kept"] > cfg.simulation.fixed_point_tol]
    if kept.size:
        stats.fixed_point_max_residual_kept = max(stats.fixed_point_max_residual_kept, float(kept.max()))


ENGINES = {"numpy": ReferenceEngine, "native": NativeEngine}
