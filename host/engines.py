"""Engines: who computes the closed loop of a run.

* ``numpy``  — the reference controller and plant (codegen).
* ``native`` — the generated C, host-compiled: its own plant and core in one process, fed the
  reference over the frame protocol on a pty, answering one SIM_ROWS frame per control period.
* a controller on a link (HIL, host/hil.py) — the firmware's core; the plant is the numpy reference.

Each has ``name`` and ``execute(cfg, scheme, on_row, progress) -> RunStats``.
"""
from __future__ import annotations

from pathlib import Path

from hemsmc.codegen.config import Config
from hemsmc.codegen.control import ReferenceController
from hemsmc.codegen.simulate import RunStats, reference_strain, run

from .build import build, frame_max
from .progress import phase
from .protocol import ProtocolError
from .session import Link, LinkError, NativeSimulation, explain_failure
from .transport import native_pty


class ReferenceEngine:
    name = "numpy"

    def prepare(self, cfg: Config) -> None:
        """Work done before the run is timed (nothing for numpy)."""

    def execute(self, cfg: Config, scheme: str, on_row, progress=None) -> RunStats:
        return run(cfg, ReferenceController(cfg), on_row, scheme=scheme, progress=progress)

    def core_info(self, cfg: Config) -> dict:
        """Real type and node counts of the inverse model that computed the control."""
        from hemsmc.codegen.model import inverse_model
        nodes = inverse_model(cfg).nodes
        return dict(real="double", core_n_Fc=int(nodes.Fc_axis.size), core_n_EI=int(nodes.EI_axis.size))


def built(cfg: Config, target: str, cache: Path | None, label: str, last=None):
    """build() of cfg for target, said as a phase; `last` (the previous result) is reused for the same config."""
    if last is not None and last[0] == cfg.hash():
        return last
    with phase(f"{label}: generate and compile the {target} build (cached by config hash)"):
        return cfg.hash(), build(cfg, target, cache)


def core_info_of(report: dict) -> dict:
    """Real type and node counts of a generated core, from its report."""
    return dict(real=report["real"], core_n_Fc=report["n_Fc"], core_n_EI=report["n_EI"])


class NativeEngine:
    name = "native"

    def __init__(self, cache: Path | None = None):
        self.cache = cache
        self.link_stats = None
        self._built = None

    def prepare(self, cfg: Config) -> Path:
        """Generate and compile (cached by hash): not part of the timed run."""
        self._built = built(cfg, "host", self.cache, self.name, self._built)
        return self._built[1].binary

    def core_info(self, cfg: Config) -> dict:
        return core_info_of(self._built[1].report)

    def execute(self, cfg: Config, scheme: str, on_row, progress=None) -> RunStats:
        binary = self.prepare(cfg)          # a cache hit after run_to_dir's prepare
        sim, n = cfg.simulation, cfg.simulation.control_period
        stats = RunStats()
        with native_pty(binary, timeout=cfg.link.timeout) as (port, proc):
            link = Link(port, cfg.link.timeout, cfg.link.retries, frame_max(cfg))
            try:
                native = NativeSimulation(link, cfg)
                native.start(scheme, reference_strain(cfg, 0.0)[0])
                for k in range(0, sim.steps, n):
                    t_update = (k + 1) * sim.h if scheme == "paper" else k * sim.h
                    r = native.period(*reference_strain(cfg, t_update))
                    _account(stats, r, cfg)
                    for i in range(n):
                        t = (k + i + 1) * sim.h
                        on_row(dict(t=t, eps_ref=reference_strain(cfg, t)[0], eps=r["eps"][i], E=r["field"],
                                    dac_code=r["code"], u=r["u"], inv_err=r["eps_mat"][i] - r["u"], s=r["s"]))
                    if progress:
                        progress(k + n, sim.steps)
            except (LinkError, ProtocolError) as exc:
                raise explain_failure(exc, proc) from exc
            finally:
                self.link_stats = link.stats.summary()
        return stats


def _account(stats: RunStats, r: dict, cfg: Config) -> None:
    stats.control_updates += 1
    stats.inverse_evaluations += r["evaluations"]
    stats.update_cost.append(r["ticks"])
    stats.fixed_point_iterations += r["iterations"]
    stats.fixed_point_cycles += int(r["cycle"])
    stats.fixed_point_cap_hits += int(r["cap"])
    if r["residual_kept"] > cfg.simulation.fixed_point_tol:
        stats.fixed_point_max_residual_kept = max(stats.fixed_point_max_residual_kept, r["residual_kept"])


ENGINES = {"numpy": ReferenceEngine, "native": NativeEngine}
