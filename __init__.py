"""hemsmc: a hysteretic PZT actuator model (HEM, 90-degree switching) turned into C firmware with
sliding-mode tracking control, and a host rig that runs it natively or on a target.

Subpackages: ``hemsmc.codegen`` (model, inverse, control, tables, C generator), ``hemsmc.host``
(command line, build, engines, link, logs, plots), ``hemsmc.firmware`` (hand-written C sources);
the shipped configs are package data under ``hemsmc/configs``.
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("hemsmc")
except PackageNotFoundError:      # a checkout that is not installed
    __version__ = "0+unknown"
