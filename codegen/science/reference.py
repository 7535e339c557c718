"""Reference waveforms: eps_d(t) and its rate for every kind of [reference], one definition.

Every engine takes the reference from here (the numpy loop, the native batch process fed by the
host, a HIL session, a stream from the host): the same numbers everywhere.

* ``sine``: offset + amplitude sin(2 pi f t) (the default; math.sin, as it always was).
* ``triangle``: offset + amplitude tri(f t), rising through the offset at t = 0 like the sine; each
  turn is a parabolic arc lasting ``rounding`` of the period (0: sharp turns), the arcs matching the
  ramps' value and slope, so the rate is finite and continuous; scaled so that the peaks are
  offset +- amplitude.
* ``steps``: ``levels`` held ``dwell`` seconds each, in turn and looped; with ``rate_limit`` > 0
  (strain/s) each move is a ramp at that rate from the previous level (0: a jump, rate 0).
* ``multisine``: offset + sum a_k sin(2 pi f_k t + phi_k); ``phases`` default to Schroeder's,
  phi_k = -pi k (k - 1) / K, which keep the crest factor low.
* ``file``: a CSV of columns t, eps_d (a header row naming them; SI units: s, strain; '#' lines
  skipped), shifted to start at t = 0 and interpolated linearly at the control instants, its rate
  the slope of the interpolant. ``file_end = "repeat"`` loops the table (the last sample is followed
  by the first, one sample spacing later); ``"refuse"`` refuses a file shorter than the run.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import math
import os
from pathlib import Path

import numpy as np

KINDS = ("sine", "triangle", "steps", "multisine", "file")
TARGET_KINDS = ("sine", "triangle", "steps")     # a real-time target generates these itself (realtime.c)
# per kind: (required keys, optional keys); `kind` itself is optional, default "sine"
KIND_KEYS = {
    "sine": (("offset", "amplitude", "frequency"), ()),
    "triangle": (("offset", "amplitude", "frequency", "rounding"), ()),
    "steps": (("levels", "dwell"), ("rate_limit",)),
    "multisine": (("offset", "frequencies", "amplitudes"), ("phases",)),
    "file": (("file", "file_end"), ()),
}
FILE_MAX_SAMPLES = 10_000_000


class ReferenceFileError(ValueError):
    """A reference file that cannot be read as t, eps_d."""


def schroeder_phases(n: int) -> tuple:
    return tuple(-math.pi * k * (k - 1) / n for k in range(1, n + 1))


def phases(ref) -> tuple:
    return tuple(ref.phases) if ref.phases is not None else schroeder_phases(len(ref.frequencies))


# --- files ------------------------------------------------------------------------------------
def read_file(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(t from 0, eps_d) of a reference CSV; ReferenceFileError naming the line."""
    st = os.stat(path)
    return _read_file(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _read_file(path: str, _mtime: int, _size: int):
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ReferenceFileError(f"reference.file {path}: not UTF-8 text (offset {exc.start})") from None
    except OSError as exc:
        raise ReferenceFileError(f"reference.file {path}: cannot read ({exc.strerror or exc})") from None
    rows = [(n, r) for n, r in enumerate(csv.reader(text.splitlines()), 1)
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ReferenceFileError(f"reference.file {path}: empty; needs a header row t,eps_d and samples")
    header = [c.strip() for c in rows[0][1]]
    if "t" not in header or "eps_d" not in header:
        raise ReferenceFileError(f"reference.file {path}:{rows[0][0]}: header {','.join(header)!r} must name "
                                 f"the columns t (s) and eps_d (strain)")
    it, ie = header.index("t"), header.index("eps_d")
    t, e = [], []
    for n, r in rows[1:]:
        try:
            tv, ev = float(r[it]), float(r[ie])
        except (ValueError, IndexError):
            raise ReferenceFileError(f"reference.file {path}:{n}: {','.join(r)!r} is not two numbers t, eps_d") from None
        if not (math.isfinite(tv) and math.isfinite(ev)):
            raise ReferenceFileError(f"reference.file {path}:{n}: {','.join(r)!r} must be finite numbers")
        if t and tv <= t[-1]:
            raise ReferenceFileError(f"reference.file {path}:{n}: t = {tv!r} must be > the previous t ({t[-1]!r})")
        t.append(tv)
        e.append(ev)
        if len(t) > FILE_MAX_SAMPLES:
            raise ReferenceFileError(f"reference.file {path}: more than {FILE_MAX_SAMPLES} samples")
    if len(t) < 2:
        raise ReferenceFileError(f"reference.file {path}: {len(t)} sample(s); needs >= 2 rows t, eps_d")
    t_arr = np.array(t)
    return t_arr - t_arr[0], np.array(e)


def file_digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _file_table(ref):
    """(times, values, period) of the file, with the wrap sample appended when it repeats."""
    t, e = read_file(ref.file)
    if ref.file_end == "repeat":
        period = t[-1] + (t[-1] - t[-2])
        return np.append(t, period), np.append(e, e[0]), period
    return t, e, None


# --- values -----------------------------------------------------------------------------------
def values(ref, t) -> tuple[np.ndarray, np.ndarray]:
    """(eps_d, its rate) at the times t (an array)."""
    t = np.asarray(t, dtype=float)
    kind = ref.kind
    if kind == "sine":
        w = 2 * math.pi * ref.frequency
        ts = t.ravel().tolist()
        v = ref.offset + ref.amplitude * np.array([math.sin(w * x) for x in ts])
        r = ref.amplitude * w * np.array([math.cos(w * x) for x in ts])
        return v.reshape(t.shape), r.reshape(t.shape)
    if kind == "triangle":
        g, dg = _rounded_triangle(ref.frequency * t, ref.rounding)
        return ref.offset + ref.amplitude * g, ref.amplitude * ref.frequency * dg
    if kind == "steps":
        return _steps(ref, t)
    if kind == "multisine":
        ts = t.ravel().tolist()
        v = np.full(len(ts), float(ref.offset))
        r = np.zeros(len(ts))
        for f, a, p in zip(ref.frequencies, ref.amplitudes, phases(ref)):
            w = 2 * math.pi * f
            v += a * np.array([math.sin(w * x + p) for x in ts])
            r += a * w * np.array([math.cos(w * x + p) for x in ts])
        return v.reshape(t.shape), r.reshape(t.shape)
    if kind == "file":
        tt, ee, period = _file_table(ref)
        x = np.mod(t, period) if period is not None else np.minimum(t, tt[-1])
        i = np.clip(np.searchsorted(tt, x, side="right") - 1, 0, tt.size - 2)
        slope = (ee[i + 1] - ee[i]) / (tt[i + 1] - tt[i])
        return ee[i] + slope * (x - tt[i]), slope
    raise ValueError(f"reference.kind = {kind!r}: must be one of {', '.join(KINDS)}")


def value(ref, t: float) -> tuple[float, float]:
    """(eps_d, its rate) at one time: the same numbers as `values` there."""
    if ref.kind == "sine":
        w = 2 * math.pi * ref.frequency
        return ref.offset + ref.amplitude * math.sin(w * t), ref.amplitude * w * math.cos(w * t)
    v, r = values(ref, np.array([t]))
    return float(v[0]), float(r[0])


def _rounded_triangle(phase: np.ndarray, rounding: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit triangle of `phase` (cycles; 0 at phase 0 rising, +1 at 1/4, -1 at 3/4) with parabolic turns
    of `rounding` cycles each, rescaled to peaks +-1; returns (value, d value / d phase)."""
    psi = np.mod(np.asarray(phase, dtype=float) + 0.25, 1.0)     # 0: the minimum, 1/2: the maximum
    g = np.where(psi <= 0.5, -1.0 + 4.0 * psi, 3.0 - 4.0 * psi)
    dg = np.where(psi <= 0.5, 4.0, -4.0)
    w = 0.5 * rounding
    if w > 0:
        d_top = psi - 0.5
        top = np.abs(d_top) < w
        g = np.where(top, 1.0 - 2.0 * w - 2.0 * d_top ** 2 / w, g)
        dg = np.where(top, -4.0 * d_top / w, dg)
        d_bot = np.where(psi < 0.5, psi, psi - 1.0)
        bot = np.abs(d_bot) < w
        g = np.where(bot, -(1.0 - 2.0 * w) + 2.0 * d_bot ** 2 / w, g)
        dg = np.where(bot, 4.0 * d_bot / w, dg)
    scale = 1.0 - 2.0 * w
    return g / scale, dg / scale


def _steps(ref, t: np.ndarray):
    levels = np.asarray(ref.levels, dtype=float)
    n = levels.size
    seg = np.floor(t / ref.dwell).astype(np.int64)
    target = levels[np.mod(seg, n)]
    previous = np.where(seg > 0, levels[np.mod(seg - 1, n)], levels[0])
    if not ref.rate_limit:
        return target, np.zeros_like(t)
    since = t - seg * ref.dwell
    move = target - previous
    ramp = since * ref.rate_limit < np.abs(move)
    v = np.where(ramp, previous + np.sign(move) * ref.rate_limit * since, target)
    return v, np.where(ramp, np.sign(move) * ref.rate_limit, 0.0)


# --- properties the checks and metrics need ---------------------------------------------------
def span(ref, run_time: float) -> tuple[float, float]:
    """(lowest, highest) eps_d over a run of `run_time` s (the whole table for a file)."""
    kind = ref.kind
    if kind in ("sine", "triangle"):
        return ref.offset - ref.amplitude, ref.offset + ref.amplitude
    if kind == "steps":
        return float(min(ref.levels)), float(max(ref.levels))
    if kind == "file":
        _, e = read_file(ref.file)
        return float(e.min()), float(e.max())
    # multisine: on a fine grid over the run (at most 2e5 points, at least 50 a period of the top frequency)
    n = int(min(2e5, max(1000, 50 * max(ref.frequencies) * run_time)))
    v, _ = values(ref, np.linspace(0.0, run_time, n + 1))
    return float(v.min()), float(v.max())


def period(ref) -> float | None:
    """The period of the reference (s), after its first: sine and triangle 1/f; steps their levels'
    dwells in turn (the first one starts with no move); multisine 1 / the greatest common divisor of
    its frequencies (as fractions of denominator <= 10^6); a repeated file its table and one sample
    spacing. None where it has none (a file that is refused when short)."""
    from fractions import Fraction
    kind = ref.kind
    if kind in ("sine", "triangle"):
        return 1.0 / ref.frequency
    if kind == "steps":
        return len(ref.levels) * ref.dwell
    if kind == "multisine":
        g = Fraction(0)
        for f in ref.frequencies:
            q = Fraction(f).limit_denominator(10**6)
            g = q if g == 0 else Fraction(math.gcd(g.numerator * q.denominator, q.numerator * g.denominator),
                                          g.denominator * q.denominator)
        return float(1 / g)
    return _file_table(ref)[2]


def table_plan(ref, period_s: float, capacity: int, step_max: int = 10_000) -> tuple[int, int]:
    """How a target's wave table of `capacity` entries holds one period of the reference, played at
    control periods of `period_s`: (step, entries), an entry every `step` periods, as few periods
    apart as the table allows. ValueError naming the key when it cannot (no period, not a whole
    number of control periods, a table too small)."""
    p = period(ref)
    if p is None:
        raise ValueError(f"reference.file_end = {ref.file_end!r}: a reference that does not repeat cannot be looped "
                         f"from a wave table; allowed: \"repeat\"")
    n = p / period_s
    periods = round(n)
    if periods < 2 or abs(n - periods) > 1e-9 * n:
        raise ValueError(f"[reference]: its period, {p:g} s, is not a whole number (>= 2) of control periods of "
                         f"{period_s:g} s: a wave table cannot loop it")
    step = next((d for d in range(1, min(periods // 2, step_max) + 1)
                 if periods % d == 0 and periods // d <= capacity), None)
    if step is None:
        fewest = min(periods // d for d in range(1, periods // 2 + 1) if periods % d == 0 and periods // d >= 2)
        raise ValueError(f"realtime.table = {capacity}: one period of the reference ({periods} control periods) "
                         f"needs a table of >= {fewest} entries; allowed: 0 .. 8192")
    return step, periods // step


def top_frequency(ref) -> float | None:
    """The highest frequency the kind is made of (Hz), checked against half the control rate; None
    where it has none (steps, file)."""
    if ref.kind in ("sine", "triangle"):
        return ref.frequency
    if ref.kind == "multisine":
        return max(ref.frequencies)
    return None


def max_rate(ref) -> float:
    """An upper bound on |d eps_d / dt| (strain/s)."""
    kind = ref.kind
    if kind == "sine":
        return ref.amplitude * 2 * math.pi * ref.frequency
    if kind == "triangle":
        return 4 * ref.amplitude * ref.frequency / (1.0 - ref.rounding)
    if kind == "steps":
        return float(ref.rate_limit or 0.0)
    if kind == "multisine":
        return sum(a * 2 * math.pi * f for f, a in zip(ref.frequencies, ref.amplitudes))
    t, e = read_file(ref.file)
    return float(np.max(np.abs(np.diff(e) / np.diff(t))))
