"""log.csv text in C (host/logfmt.c): every double as repr writes it, integers as str, and the Python
fallback the same text."""
import numpy as np
import pytest

from hemsmc.codegen.science.simulate import LOG_COLUMNS
from hemsmc.host import log as L
from hemsmc.host.logfmt import formatter
from tools import require_tool

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.1, 0.3, 1e-4, 1e-5, 9.999e-5, 1e15, 1e16, 9999999999999998.0, 1e22, 1e23,
           5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, float("nan"), float("inf"), -float("inf"),
           609375.0, 2.0 ** 53, 2.0 ** 53 + 2, 1 / 3, 0.0625, 1234.5]


def _values(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2 ** 64, size=200_000, dtype=np.uint64)          # every exponent and sign
    typical = rng.normal(size=100_000) * 10.0 ** rng.integers(-12, 9, size=100_000)
    edges = [2.0 ** e for e in range(-1074, 1024)] + [float(f"{d}e{e}") for d in range(1, 200)
                                                      for e in (-20, -5, -4, -3, 0, 3, 15, 16, 22)]
    return np.concatenate([bits.view(np.float64), typical, edges, SPECIAL, np.arange(-3000, 3000) * 1e-4])


@pytest.mark.parametrize("seed", [1, 2])
def test_doubles_are_written_as_repr_writes_them(seed):
    require_tool("cc")
    fast = formatter()
    assert fast is not None
    x = _values(seed)
    assert fast.lines([x], [False]) == "".join(repr(v) + "\n" for v in x.tolist())


def test_integer_columns_are_written_as_str_and_rows_joined():
    require_tool("cc")
    codes = np.arange(-70_000, 70_000)
    t = codes * 1e-4
    assert formatter().lines([codes, t], [True, False]) == "".join(f"{c},{v!r}\n" for c, v in
                                                                    zip(codes.tolist(), t.tolist()))


def _block(rng, rows=40, n=10):
    per = rows // n
    return dict(t=np.arange(1, rows + 1) * 1e-4, eps_ref=rng.normal(size=rows) * 1e-3,
                eps=np.append(rng.normal(size=rows - 1) * 1e-3, 0.0), E=L.Held(rng.normal(size=per) * 1e6, n),
                dac_code=L.Held(rng.integers(0, 256, size=per).astype(np.uint16), n),
                u=L.Held(rng.normal(size=per) * 1e-3, n), inv_err=rng.normal(size=rows) * 1e-8,
                s=L.Held(np.array([np.nan, -np.inf, 1.5, -0.0]), n))


def _rows(block):
    cols = {c: (block[c].expand() if isinstance(block[c], L.Held) else block[c]) for c in LOG_COLUMNS}
    return [{c: (int(cols[c][i]) if c == "dac_code" else float(cols[c][i])) for c in LOG_COLUMNS}
            for i in range(cols["t"].size)]


@pytest.mark.parametrize("fast", [True, False])
def test_a_block_is_written_as_its_rows_are(tmp_path, monkeypatch, fast):
    """LogWriter.write_block (in C, and in Python without a compiler) gives write's bytes."""
    if fast:
        require_tool("cc")
    else:
        monkeypatch.setattr("hemsmc.host.logfmt.formatter", lambda: None)
    block = _block(np.random.default_rng(3))
    with L.LogWriter(tmp_path / "rows.csv") as log:
        for row in _rows(block):
            log.write(row)
    with L.LogWriter(tmp_path / "block.csv") as log:
        log.write_block(block)
        log.write_block({c: v[:0] if not isinstance(v, L.Held) else L.Held(v.values[:0], v.n)
                         for c, v in block.items()})                  # an empty block writes nothing
        assert log.rows == 40
    assert (tmp_path / "block.csv").read_bytes() == (tmp_path / "rows.csv").read_bytes()


def test_a_block_of_unequal_columns_is_refused(tmp_path):
    block = _block(np.random.default_rng(4))
    block["eps"] = block["eps"][:-1]
    with pytest.raises(ValueError, match="unequal length"):
        L.LogWriter(tmp_path / "log.csv").write_block(block)
    assert not (tmp_path / "log.csv").exists()
