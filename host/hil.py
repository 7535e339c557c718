"""Hardware-in-the-loop sessions: the firmware's core on a target, the plant simulated here.

The target is reached through serial.serial_for_url: a real port, QEMU's UART
(``--qemu``: the MCU image on an emulated Cortex-M4F) or the host build on a
pseudo-terminal (``--native-pty``). The loop is codegen.science.simulate.run in the
sampled scheme (a real target cannot iterate on the plant), the plant the
converged numpy model; only the controller is remote.
"""
from __future__ import annotations

from contextlib import ExitStack, contextmanager
from pathlib import Path

from hemsmc.codegen.config import Config
from hemsmc.codegen.science.simulate import Plant, RunStats, run

from .build import BuildError
from .engines import built, core_info_of, plant_of
from .progress import phase
from .link.protocol import CLOCK_SOURCES, ProtocolError
from .link.session import Link, LinkError, RemoteController, explain_failure, real_name
from .link.transport import native_pty, open_url


def law_warning(cfg: Config, config_path) -> str | None:
    """Why a session of this config will not track, and the config to use instead (None: it will).

    A session runs the causal sampled scheme, where law (21) does not track (the stiff pole): a
    config written for the paper's implicit scheme runs there at many times its error."""
    if cfg.controller.law != "paper":
        return None
    from hemsmc.codegen.config import shipped_configs
    path = Path(config_path)
    sampled = path.with_name(path.name.replace("paper_", "sampled_"))
    if sampled != path and path.exists() and sampled.exists():
        use = f"use --config {sampled}"
    elif sampled != path and sampled.name.removesuffix(".toml") in shipped_configs():
        use = f"use --config {sampled.name.removesuffix('.toml')}"
    else:
        use = "add --set controller.law=discrete"
    scheme = (" (written for the paper's implicit scheme, simulation.scheme = \"paper\")"
              if cfg.simulation.scheme == "paper" else "")
    return (f"{path}{scheme} has controller.law = \"paper\", law (21); a session runs the sampled scheme, "
            f"where law (21) does not track (the stiff pole: about 18 % max error in case 1); for the "
            f"discrete law designed for this loop {use}")


class HilEngine:
    """An engine (host/engines.py) whose controller is firmware on a link."""
    plant = None

    def __init__(self, mode: str, port: str | None = None, cache: Path | None = None,
                 wrap=None, target: str = "mps2-an386", plant=None):
        if mode not in ("port", "qemu", "native-pty"):
            raise ValueError(f"mode {mode!r}")
        self.mode, self.port_url, self.cache = mode, port, cache
        self.target = target          # the MCU board QEMU runs (host/link/qemu.py MACHINES)
        self.name = {"port": "hil-port", "qemu": "hil-qemu", "native-pty": "hil-native-pty"}[mode]
        self.wrap = wrap              # optional port wrapper: fault injection (host/link/faults.py)
        self.plant = plant            # a PlantSpec (host/engines.py): the plant is not the controller's model
        self.link_stats = None
        self.image = None
        self.hello = None
        self._built = None
        self.qemu_shift = None        # -icount shift under QEMU (None: qemu.DEFAULT_SHIFT)

    def prepare(self, cfg: Config) -> None:
        """Build (cached by hash) the image for cfg; nothing to build for a real port."""
        if self.mode != "port":
            self._built = built(cfg, self.target if self.mode == "qemu" else "host", self.cache, self.name,
                                self._built, self.plant)
            self.image = self._built[1]

    def core_info(self, cfg: Config) -> dict:
        """Real type and node counts of the core, and where the target's clock comes from, as the
        firmware announced them at HELLO."""
        if self.hello is None:
            return core_info_of(self.image.report) if self.image else {}
        clock = CLOCK_SOURCES.get(self.hello.clock, f"code {self.hello.clock}")
        return dict(real=real_name(self.hello.real_size), core_n_Fc=self.hello.n_Fc, core_n_EI=self.hello.n_EI,
                    target_clock=clock)

    @contextmanager
    def _port(self, cfg: Config):
        if self.mode == "port":
            port = open_url(self.port_url, cfg.link.baud, cfg.link.timeout)
            try:
                yield port, None
            finally:
                port.close()
        elif self.mode == "native-pty":
            with native_pty(self.image.binary, cfg.link.baud, cfg.link.timeout) as (port, proc):
                yield port, proc
        else:
            from .link import qemu
            if qemu.find_qemu() is None:
                raise BuildError("qemu-system-arm not found: apt-get install qemu-system-arm")
            shift = qemu.DEFAULT_SHIFT if self.qemu_shift is None else self.qemu_shift
            with ExitStack() as stack:
                with phase(f"{self.name}: QEMU {qemu.MACHINES[self.target].name} start"):
                    q = stack.enter_context(qemu.launch(self.image.binary, shift, target=self.target))
                    port = open_url(q.url, cfg.link.baud, cfg.link.timeout)
                stack.callback(port.close)
                yield port, q.process

    connect = _port   # the started target and its port, for other kinds of session (host/stream)

    def execute(self, cfg: Config, scheme: str, on_row, progress=None) -> RunStats:
        if scheme != "sampled":
            raise ValueError(f"scheme {scheme!r}: a HIL session runs the sampled scheme only "
                             f"(the paper's implicit scheme iterates on the plant; use simulate or run)")
        self.prepare(cfg)                   # a cache hit after run_to_dir's prepare
        with self._port(cfg) as (port, proc):
            link = Link(self.wrap(port) if self.wrap else port, cfg.link.timeout, cfg.link.retries)
            try:
                controller = RemoteController(link, cfg, self.name)
                self.hello = controller.hello
                return run(cfg, controller, on_row, scheme="sampled", plant=Plant(plant_of(cfg, self.plant)),
                           progress=progress)
            except (LinkError, ProtocolError) as exc:
                raise explain_failure(exc, proc) from exc
            finally:
                self.link_stats = link.stats.summary()
                if hasattr(self.wrap, "report"):            # a FaultInjection (--faults)
                    self.link_stats["faults"] = self.wrap.report(self.link_stats)

    def report(self, stats: RunStats) -> dict:
        """Cost of the target's updates: instructions under QEMU's -icount, microseconds natively."""
        costs = [c for c in stats.update_cost if c]
        if not costs:
            return {}
        if self.mode == "qemu":
            from .link import qemu
            clock_hz = qemu.MACHINES[self.target].cpu_hz
            ins = [qemu.instructions_from_ticks(c, qemu.DEFAULT_SHIFT, clock_hz) for c in costs]
            return dict(update_instructions_mean=sum(ins) / len(ins), update_instructions_max=max(ins),
                        icount_shift=qemu.DEFAULT_SHIFT, qemu_target=self.target)
        if self.mode == "native-pty":
            return dict(update_cost_us_mean=sum(costs) / len(costs), update_cost_us_max=max(costs))
        return {}
