"""Shared test helpers: the configs of the repository, loaded with overrides."""
from pathlib import Path

from hemsmc.codegen import config

ROOT = Path(__file__).resolve().parent.parent
CASE1 = ROOT / "configs" / "paper_case1.toml"
CASE2 = ROOT / "configs" / "paper_case2.toml"


def load(path=CASE1, *overrides):
    return config.load(path, list(overrides))
