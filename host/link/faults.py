"""Fault injection from the command line: ``--faults "corrupt=P,drop=P,dup=P,delay=S,seed=N,unit=frame"``.

parse_faults() validates the text (one-line errors naming the key and the allowed range) against
the config's link timing and returns a FaultInjection: a port wrapper (give it to an engine as
``wrap``) that builds one host.link.transport.FaultyPort per port it wraps and reports, for
metrics.json -> link -> faults, what was injected and what the link recovered.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from .transport import FaultyPort

KEYS = ("corrupt", "drop", "dup", "delay", "seed", "unit")
HELP = ("fault injection on the link, both ways: corrupt=P,drop=P,dup=P (probabilities per frame, "
        "or per byte with unit=byte), delay=S (each frame S seconds late), seed=N")


class FaultSpecError(ValueError):
    """A bad --faults text; the message names the key, the value and what is allowed."""


@dataclass(frozen=True)
class FaultSpec:
    corrupt: float = 0.0
    drop: float = 0.0
    dup: float = 0.0
    delay: float = 0.0
    seed: int = 0
    unit: str = "frame"


def parse_faults(text: str, link_timeout: float | None = None) -> FaultSpec:
    """'corrupt=0.01,drop=0.01,seed=7' -> FaultSpec. link_timeout: refuse a delay no answer survives."""
    values: dict = {}
    for item in text.split(","):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or not key or not value:
            raise FaultSpecError(f"--faults {text!r}: {item.strip()!r} must be key=value, keys {', '.join(KEYS)}")
        if key not in KEYS:
            raise FaultSpecError(f"--faults {key}: unknown key; allowed: {', '.join(KEYS)}")
        if key in values:
            raise FaultSpecError(f"--faults {key}: given twice")
        values[key] = _value(key, value)
    total = sum(values.get(k, 0.0) for k in ("corrupt", "drop", "dup"))
    if total > 1.0:
        raise FaultSpecError(f"--faults corrupt + drop + dup = {total:g}: must be <= 1 (one fault per "
                             f"{values.get('unit', 'frame')} at most)")
    spec = FaultSpec(**values)
    if link_timeout is not None and 2 * spec.delay >= link_timeout:
        raise FaultSpecError(f"--faults delay={spec.delay:g}: must be < {link_timeout / 2:g} s, half of "
                             f"link.timeout ({link_timeout:g} s), or no answer arrives in time")
    return spec


def _value(key: str, text: str):
    if key == "unit":
        if text not in ("frame", "byte"):
            raise FaultSpecError(f"--faults unit={text}: must be frame or byte")
        return text
    if key == "seed":
        try:
            seed = int(text, 10)
        except ValueError:
            seed = -1
        if seed < 0:
            raise FaultSpecError(f"--faults seed={text}: must be an integer >= 0")
        return seed
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if key == "delay":
        if not 0.0 <= v <= 60.0:
            raise FaultSpecError(f"--faults delay={text}: must be a number of seconds in [0, 60]")
        return v
    if not 0.0 <= v <= 1.0:
        raise FaultSpecError(f"--faults {key}={text}: must be a probability in [0, 1]")
    return v


class FaultInjection:
    """Port wrapper of a FaultSpec; one FaultyPort per wrapped port, seeded seed, seed + 1, ...
    (port_type: a FaultyPort subclass, e.g. one that also records what it did)."""

    port_type = FaultyPort

    def __init__(self, spec: FaultSpec):
        self.spec = spec
        self.ports: list[FaultyPort] = []

    def __call__(self, port) -> FaultyPort:
        s = self.spec
        faulty = self.port_type(port, seed=s.seed + len(self.ports), drop=s.drop, corrupt=s.corrupt,
                            dup=s.dup, delay=s.delay, unit=s.unit)
        self.ports.append(faulty)
        return faulty

    def report(self, link: dict, recovered: dict | None = None, lost: dict | None = None) -> dict:
        """What was injected (per direction) and what the link recovered (from its statistics);
        a command adds what it recovered beyond the link's retries (`recovered`) and what it lost."""
        injected: dict = {}
        for port in self.ports:
            for direction, counts in port.injected_by_direction().items():
                d = injected.setdefault(direction, {})
                for k, v in counts.items():
                    d[k] = d.get(k, 0) + v
        out = dict(spec=asdict(self.spec),
                   injected=injected,
                   recovered=dict(retries=link.get("retries", 0), bad_frames_dropped=link.get("crc_errors", 0),
                                  stale_or_duplicate_frames=link.get("stale_frames", 0),
                                  requests_answered=link.get("requests", 0), **(recovered or {})))
        if lost is not None:
            out["lost"] = lost
        return out
