"""The firmware's libFuzzer targets (tests/fuzz/): each builds with clang's sanitizers, passes its seed
corpus and a short fuzzing run, and its invariants catch a firmware that breaks them.

The long run (README): python3 tests/fuzz/targets.py run OUT NAME -runs=10000000
"""
from concurrent.futures import ThreadPoolExecutor

import pytest

from hemsmc.firmware import FIRMWARE_DIR

import targets  # noqa: E402  (tests/fuzz/, put on sys.path by conftest.py)

SMOKE_S = 3                    # per target (two at a time); the long run is documented, not in the suite


@pytest.fixture(scope="module")
def built(fuzz_built):
    return fuzz_built


def test_each_target_passes_its_corpus_and_a_smoke_run(built):
    out, exes = built

    def smoke(name):
        t = targets.TARGETS[name]
        return name, targets.run(t, exes[name], out, [f"-max_total_time={SMOKE_S}", "-seed=1",
                                                      "-print_final_stats=1"], timeout=SMOKE_S + 60)

    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(smoke, exes))
    for name, proc in results:
        assert proc.returncode == 0, f"{name}:\n{proc.stderr[-3000:]}"
        assert "INITED" in proc.stderr and "Done" in proc.stderr, proc.stderr[-2000:]
        runs = int(proc.stderr.split("stat::number_of_executed_units:")[1].split()[0])
        assert runs > len(list(targets.TARGETS[name].corpus.iterdir())), f"{name}: {runs} executions"


def test_the_seed_corpus_speaks_the_current_protocol():
    """Every RT_START framed in a handlers seed has the body length of the wire format now (the seeds
    of an older protocol would only exercise its length error, never a run)."""
    from hemsmc.host.link import protocol as P
    from hemsmc.host.link import wire as W
    starts = 0
    for real in ("float", "double"):
        for seed in (targets.HERE / "corpus" / f"handlers_{real}").iterdir():
            data, pos = seed.read_bytes()[3:], 0
            while pos + 1 < len(data):
                op, n = data[pos] % 8, data[pos + 1]
                pos += 2
                if op == 0 and n >= 2 and data[pos] == P.RT_START:
                    starts += 1
                    assert n - 2 == W.body_length("RT_START", 4), (seed.name, n)
                pos += n if op <= 1 else 0
    assert starts >= 10


# Firmware that breaks an invariant, and a seed of the corpus that shows it at once
MUTANTS = {
    "reports a code it did not write": ("dac_write(out.code);", "dac_write(out.code ^ 1u);"),
    "answers a retry after SAFE from the cache": ("            cache_state = CACHE_STALE;\n        return;",
                                                  "        return;"),
    "keeps its lockstep session through a real-time run": ("        if (rt == HEMSMC_RT_TOOK_DAC)\n            release_dac();",
                                                           "        (void)0;"),
    "lets incoming bytes hold off the watchdog": ("        }\n    }\n    watch();", "        }\n    } else\n        watch();"),
}


def test_the_invariants_catch_a_broken_firmware(built, tmp_path):
    out, _ = built
    source = (FIRMWARE_DIR / "main.c").read_text()
    t = targets.TARGETS["handlers_m4_float"]

    def check(item):
        k, (mutation, (old, new)) = item
        assert source.count(old) == 1, mutation
        work = tmp_path / f"mutant{k}"
        work.mkdir()
        (work / "main.c").write_text(source.replace(old, new))
        exe = targets.build(t, work, main_dir=work, core_from=out)
        return mutation, targets.run(t, exe, work, ["-runs=0"], timeout=60)

    with ThreadPoolExecutor(2) as pool:
        for mutation, proc in pool.map(check, enumerate(MUTANTS.items())):
            assert proc.returncode != 0 and "invariant violated" in proc.stderr, (mutation, proc.stderr[-2000:])
