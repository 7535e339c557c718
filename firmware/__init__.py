"""Hand-written firmware sources (C99) that do not depend on the config; shipped as package data."""
from pathlib import Path

FIRMWARE_DIR = Path(__file__).resolve().parent
