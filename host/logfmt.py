"""log.csv text of a block of rows in C (host/logfmt.c): the same text as Python's formatting of the
rows (floats by repr, integers by str), without a Python object per cell.

The library is compiled once per compiler and source (cached beside the builds, host/build.py
cache_root) and loaded with ctypes. Cells the C side leaves open (subnormals, inf, nan and the
rare exact cases of the shortest-digit search) are formatted by Python. Without a compiler
`formatter()` is None and host/log.py formats in Python: the same text, slower.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("logfmt.c")
CELL = 32                                   # bytes a cell, as in logfmt.c
FLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-shared", "-fPIC"]
_MASK = (1 << 64) - 1
_loaded: dict = {}


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """5^-q (as 2^(bits(5^q) - 1 + 125) / 5^q, rounded up) and 5^i (its top 125 bits), (low, high)
    64-bit words: what logfmt.c's digit search multiplies by."""
    inv, pos = [], []
    for q in range(342):
        p = 5 ** q
        v = (1 << (p.bit_length() - 1 + 125)) // p + 1
        inv += [v & _MASK, v >> 64]
    for i in range(326):
        p = 5 ** i
        j = p.bit_length() - 125
        v = p >> j if j >= 0 else p << -j
        pos += [v & _MASK, v >> 64]
    return np.array(inv, dtype=np.uint64), np.array(pos, dtype=np.uint64)


def _compile(cc: str, cache: Path) -> Path:
    source = SOURCE.read_bytes()
    key = hashlib.sha256("|".join([cc, *FLAGS]).encode() + b"\0" + source).hexdigest()[:20]
    lib = cache / "logfmt" / f"logfmt-{key}.so"
    if not lib.exists():
        lib.parent.mkdir(parents=True, exist_ok=True)
        tmp = lib.with_name(lib.name + f".tmp{os.getpid()}")
        proc = subprocess.run([cc, *FLAGS, str(SOURCE), "-o", str(tmp)], capture_output=True, text=True)
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            raise OSError(f"{cc}: {proc.stderr.strip()}")
        os.replace(tmp, lib)
    return lib


class Formatter:
    def __init__(self, path: Path):
        self.lib = ctypes.CDLL(str(path))
        p, long_ = ctypes.c_void_p, ctypes.c_long
        self.lib.logfmt_init.argtypes = [p, p]
        self.lib.logfmt_cells.argtypes = [p, long_, long_, p, p, p]
        self.lib.logfmt_cells.restype = long_
        self.lib.logfmt_join.argtypes = [p, p, long_, long_, p]
        self.lib.logfmt_join.restype = long_
        self._tables = _tables()                       # kept alive: the library copies them
        self.lib.logfmt_init(*(t.ctypes.data for t in self._tables))

    def lines(self, columns: list[np.ndarray], is_int: list[bool]) -> str:
        """The rows of equal-length columns as comma-separated lines (integer columns by str(int),
        the others by repr(float))."""
        x = np.ascontiguousarray(np.column_stack([np.asarray(c, dtype=float) for c in columns]))
        rows, cols = x.shape
        n = rows * cols
        kinds = np.array(is_int, dtype=np.uint8)
        cells = np.empty((n, CELL), dtype=np.uint8)
        length = np.empty(n, dtype=np.uint8)
        if self.lib.logfmt_cells(x.ctypes.data, n, cols, kinds.ctypes.data, cells.ctypes.data, length.ctypes.data):
            flat = x.ravel()
            for i in np.flatnonzero(length == 0).tolist():
                v = flat[i]
                text = (str(int(v)) if kinds[i % cols] else repr(float(v))).encode()
                cells[i, :len(text)] = np.frombuffer(text, dtype=np.uint8)
                length[i] = len(text)
        out = np.empty(n * (CELL + 1), dtype=np.uint8)
        used = self.lib.logfmt_join(cells.ctypes.data, length.ctypes.data, rows, cols, out.ctypes.data)
        return out[:used].tobytes().decode("ascii")


def formatter() -> Formatter | None:
    """The C formatter (compiled on first use, then cached), or None without a working compiler."""
    from .build import BuildError, cache_root, find_compiler
    root = cache_root()
    if root not in _loaded:
        try:
            _loaded[root] = Formatter(_compile(find_compiler("sim"), root))
        except (BuildError, OSError):
            _loaded[root] = None
    return _loaded[root]
