"""The distribution as a user gets it: a wheel installed into a fresh virtual environment and
used from a directory outside the checkout."""
import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from helpers import ROOT
from tools import require_tool


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "-w", str(out), str(ROOT)], check=True, capture_output=True)
    (path,) = out.glob("hemsmc-*.whl")
    return path


def test_wheel_installs_only_the_hemsmc_namespace(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    assert tops - dist_info == {"hemsmc"} and len(dist_info) == 1, sorted(tops)
    for needed in ("hemsmc/__main__.py", "hemsmc/codegen/templates/hemsmc_core.c.j2", "hemsmc/firmware/main.c",
                   "hemsmc/firmware/boards/mps2-an386/link.ld", "hemsmc/firmware/boards/cortex_m.h",
                   "hemsmc/firmware/boards/stm32f405/tables-ram/tables.ld", "hemsmc/configs/paper_case1.toml",
                   "hemsmc/configs/sampled_case1.toml"):
        assert needed in names, needed
    assert not any(n.startswith(("hemsmc/tests/", "hemsmc/bench/", "hemsmc/.ci/")) for n in names)
    # every module and firmware file of the checkout ships (a sub-package missing from pyproject would not)
    for folder in ("codegen", "host", "firmware"):
        for path in (ROOT / folder).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix in (".py", ".c", ".h", ".j2", ".ld", ""):
                assert f"hemsmc/{path.relative_to(ROOT).as_posix()}" in names, path.relative_to(ROOT)


def test_installed_package_runs_outside_the_checkout(wheel, tmp_path):
    """experiment, generate + make and hil --qemu from a fresh venv in a directory of its own."""
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=True).create(env_dir)   # deps from this machine
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheel)], check=True, capture_output=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(PATH=f"{env_dir / 'bin'}{os.pathsep}{env['PATH']}", HEMSMC_CACHE=str(tmp_path / "cache"),
               MPLBACKEND="Agg")

    def hemsmc(*args):
        r = subprocess.run(["hemsmc", *args], cwd=work, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"hemsmc {' '.join(args)}:\n{r.stdout}\n{r.stderr}"
        return r

    where = subprocess.run([str(py), "-c", "import hemsmc; print(hemsmc.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).is_relative_to(env_dir), where              # the installed copy, not the checkout
    assert "paper_case1" in hemsmc("configs").stdout
    r = subprocess.run([str(py), "-m", "hemsmc", "--help"], cwd=work, env=env, capture_output=True, text=True)
    assert r.returncode == 0 and "experiment" in r.stdout

    hemsmc("experiment", "--engine", "native", "--no-compare", "--out", "x")   # the comparison: test_report
    assert (work / "x" / "summary.md").stat().st_size > 0
    hemsmc("generate", "--config", "paper_case1", "--target", "mps2-an386", "--out", "fw")
    subprocess.run(["make", "-s", "-C", "fw"], cwd=work, env=env, check=True, capture_output=True)
    assert (work / "fw" / "build" / "hemsmc.elf").exists()
    hemsmc("hil", "--qemu", "--config", "sampled_case1", "--out", "y", "--no-figures")
    assert len((work / "y" / "log.csv").read_text().splitlines()) > 5000


def test_config_by_name_or_path(tmp_path, monkeypatch):
    from hemsmc.codegen import config
    assert config.resolve("paper_case1") == config.SHIPPED_DIR / "paper_case1.toml"
    assert config.resolve("paper_case1.toml") == config.SHIPPED_DIR / "paper_case1.toml"
    local = tmp_path / "paper_case1.toml"                      # a path that exists wins over the name
    local.write_text((config.SHIPPED_DIR / "sampled_case1.toml").read_text())
    monkeypatch.chdir(tmp_path)                                # back where it was after the test
    assert config.resolve("paper_case1.toml") == Path("paper_case1.toml")
    assert config.load("paper_case1.toml").controller.law == "discrete"
    with pytest.raises(config.ConfigError, match="shipped: .*paper_case1"):
        config.resolve("no_such_case")


BLOCK = """
import sys
class Block:                                  # the optional extras [fit] and [sweep] not installed
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("scipy", "dask", "distributed", "bokeh"):
            raise ImportError(f"No module named {name!r} (blocked)")
sys.meta_path.insert(0, Block())
from hemsmc.host import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def test_without_the_optional_extras_the_generator_and_runs_work(tmp_path):
    """Only the core dependencies: generate, run (native) and simulate work; fit, identify and sweep say
    in one line which extra they need (exit 2) and write nothing."""
    require_tool("cc")
    env = dict(os.environ, HEMSMC_CACHE=str(tmp_path / "cache"), MPLBACKEND="Agg")

    def hemsmc(*args):
        return subprocess.run([sys.executable, "-c", BLOCK, *args], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=300)

    for args in (["generate", "--config", "sampled_case1", "--out", "g"],
                 ["run", "--config", "sampled_case1", "--set", "simulation.steps=500", "--out", "r", "--no-figures"]):
        r = hemsmc(*args)
        assert r.returncode == 0, r.stderr
    data = tmp_path / "loops.csv"
    data.write_text("t,E,eps\n" + "".join(f"{k * 1e-3},{1e5 * k},{1e-6 * k}\n" for k in range(1, 200)))
    for args, extra in ((["fit", "--config", "sampled_case1", "--data", str(data), "--fit", "material.eps_R",
                          "--out", "f"], "hemsmc[fit]"),
                        (["identify", "--config", "sampled12_case1", "--native-pty", "--out", "i"], "hemsmc[fit]"),
                        (["sweep", "--config", "sampled_case1", "--spec", "sweep_case1_densities", "--out", "s"],
                         "hemsmc[sweep]")):
        r = hemsmc(*args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and extra in lines[0], (args[0], r.stderr)
        assert not (tmp_path / args[-1]).exists()
