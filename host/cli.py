"""hemsmc command line: a thin layer over the library.

Every command that takes --config also takes --set section.key=value
(repeatable), validated like the file. Bad input exits with status 2 and one
line naming the field and what is allowed.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from hemsmc.codegen import config as config_mod
from hemsmc.codegen.config import ConfigError

from .build import BuildError
from .inputs import InputError, check_out_dir, check_out_file, read_text, write_text_atomic
from .progress import phase
from .link.protocol import ProtocolError
from .link.session import LinkError
from .signals import Terminated, exit_status, stop_signals_raise


class UsageError(InputError):
    """Bad command-line input (other than the config): one line, exit status 2."""


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True,
                   help="TOML config: a path, or the name of a shipped config (hemsmc configs lists them)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable), e.g. --set controller.law=discrete")


def _add_plant(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", default=None, metavar="PLANT.toml",
                   help="the plant's config (a path or a shipped name): the simulated plant takes its material, "
                        "densities, quadrature, actuator, initial, poling and [plant] from it, the controller "
                        "everything from --config (default: the plant is --config's model)")
    p.add_argument("--plant-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a value of the --plant config (repeatable)")


def _plant(args, cfg: config_mod.Config):
    """The PlantSpec of --plant (host/engines.py), checked against cfg; None without --plant."""
    if getattr(args, "plant", None) is None:
        if getattr(args, "plant_set", None):
            raise UsageError(f"--plant-set {args.plant_set[0]!r}: needs --plant PLANT.toml")
        return None
    from .engines import PlantSpec
    try:
        plant = config_mod.load(args.plant, args.plant_set, option="--plant", set_option="--plant-set")
    except ConfigError as exc:
        text = str(exc)
        raise ConfigError(text if text.startswith("--plant") else f"--plant {args.plant}: {text}") from None
    spec = PlantSpec(plant, Path(args.plant).stem)
    cfg.with_plant(plant, f"--plant {args.plant}")      # the two configs agree, before anything runs
    return spec


def _add_scheme(p: argparse.ArgumentParser, hil: bool = False) -> None:
    if hil:
        p.add_argument("--scheme", choices=("sampled",), default=None,
                       help="a session runs the causal sampled scheme only (a target cannot iterate on the plant)")
        return
    p.add_argument("--scheme", choices=("paper", "sampled"), default=None,
                   help="paper: implicit, iterated at updates; sampled: causal, as firmware runs "
                        "(default: simulation.scheme of the config)")


def _add_run_args(p: argparse.ArgumentParser, hil: bool = False) -> None:
    """--config, --set, --plant, --scheme, --out, --no-figures: the arguments of every closed-loop run."""
    _add_config(p)
    _add_plant(p)
    _add_scheme(p, hil)
    _add_out(p)
    p.add_argument("--no-figures", action="store_true", help="skip the figures")


def _add_out(p: argparse.ArgumentParser, help: str = "output directory", force_also: str = "") -> None:
    """--out DIR and --force, of every command that writes a run directory (host/outdir.py)."""
    p.add_argument("--out", required=True, help=help)
    p.add_argument("--force", action="store_true",
                   help="write into an --out holding another run's outputs, removing those first" + force_also)


# what does not change a run's outputs (or is in the config hash): the same run on another port is the same run
_NOT_IDENTITY = ("out", "force", "no_figures", "no_html", "func", "command", "config", "set", "port", "plant",
                 "plant_set")


def _claim(args, config_hash, resume: bool = False, own: tuple = (), identity: dict | None = None,
           measured: tuple = ()):
    """The --out of this command, claimed for this run (host/outdir.py): refused when it holds another's,
    or `measured` data (without --force)."""
    from .outdir import claim
    if identity is None:
        identity = {k: v for k, v in vars(args).items() if k not in _NOT_IDENTITY}
        identity["config_hash"] = config_hash
        if getattr(args, "plant", None) is not None:
            identity["plant_config_hash"] = config_mod.load(args.plant, args.plant_set).hash()
    return claim(Path(args.out), args.command, identity, args.force, resume, own, measured)


def _run_engine(args, engine, scheme=None) -> dict:
    from .run import run_to_dir
    cfg = _load(args)
    engine.plant = _plant(args, cfg)
    with _claim(args, cfg.hash()) as claim:
        metrics = run_to_dir(cfg, engine, Path(args.out), scheme or args.scheme,
                             figures=not args.no_figures, case=Path(args.config).stem)
        _summary(metrics, claim)
    return metrics


def _add_engine(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", choices=("numpy", "native"), default="numpy",
                   help="numpy reference, or the generated C compiled for this host (default: numpy)")


def _load(args) -> config_mod.Config:
    return config_mod.load(args.config, args.set)


def cmd_simulate(args) -> int:
    from .engines import ReferenceEngine
    _run_engine(args, ReferenceEngine())
    return 0


def _load_firmware_config(args) -> config_mod.Config:
    """The config with the --bits / --real shorthands applied like --set."""
    extra = []
    if getattr(args, "bits", None) is not None:
        extra.append(f"dac.bits={args.bits}")
    if getattr(args, "real", None) is not None:
        extra.append(f"firmware.real={args.real}")
    return config_mod.load(args.config, args.set + extra)


def cmd_generate(args) -> int:
    from hemsmc.codegen import render
    cfg = _load_firmware_config(args)
    profile = None
    if args.board is not None:
        if args.target != "stm32f405":
            raise UsageError(f"--board {args.board}: board profiles are for --target stm32f405")
        from .boards import load_board
        profile = load_board(args.board)
    try:
        render.check_prefix(args.prefix)
    except ValueError as exc:
        raise UsageError(f"--prefix {exc}") from None
    if args.target and args.prefix != render.PREFIX:
        raise UsageError(f"--prefix {args.prefix}: the firmware tree of --target calls the core by its "
                         f"{render.PREFIX}_ names; --prefix is for the core as a library (without --target)")
    if args.target:
        from .build import board_profile
        profile = board_profile(cfg, args.target, profile)     # the config checked before anything is written
    check_out_dir(Path(args.out))
    if args.target:
        from .build import export_tree
        with phase(f"generate and build the {args.target} tree"):
            r = export_tree(cfg, Path(args.out), args.target, profile)
        board = f", board {profile.name}" if profile else ""
        print(f"firmware tree for {args.target}{board} in {args.out} (config {r['config_hash'][:12]}, {r['real']}, "
              f"m = {r['dac_bits']}); build: make -C {args.out}")
        if r["size"]:
            z = r["size"]
            print(f"arm-none-eabi-size: text {z['text']}, data {z['data']}, bss {z['bss']} bytes "
                  f"(flash {z['flash']}, RAM {z['ram']})")
    else:
        with phase("generate the core"):
            gen = render.with_prefix(render.generate(cfg, plant=args.with_plant, example=True), args.prefix)
            paths = render.write(gen, Path(args.out))
        r = gen.report
        print(f"generated {len(paths)} files in {args.out} (config {r['config_hash'][:12]}, {r['real']}, "
              f"m = {r['dac_bits']}): {', '.join(sorted(Path(p).name for p in paths))}")
    print(f"core quadrature: {r['n_Fc']} Fc x {r['n_EI']} E_I nodes (E_I every {r['ei_stride_levels']} DAC "
          f"codes, maps every {r['map_pitch_codes']}), forward error {r['forward_error']:.3g} "
          f"(accuracy {r['accuracy']:g})")
    w = r["search_window"]
    window = f"within {w} grid point{'s' if w != 1 else ''}" if w else "over the whole range"
    cost = (f"; at most about {r['m4_update_instructions']:,} instructions an update on a Cortex-M4F"
            if r["m4_update_instructions"] else "")
    print(f"tables: {r['flash_bytes']} bytes flash, workspace {r['ram_bytes']} bytes RAM; "
          f"{r['max_trials']} period passes at most per update (the search {window}){cost}")
    return 0


def cmd_run(args) -> int:
    from .engines import NativeEngine
    _run_engine(args, NativeEngine())
    return 0


def cmd_hil(args) -> int:
    from .hil import HilEngine
    _warn_law(args, _load(args))
    mode = "qemu" if args.qemu else ("native-pty" if args.native_pty else "port")
    metrics = _run_engine(args, HilEngine(mode, args.port, wrap=_fault_wrapper(args), target=args.target), "sampled")
    link = dict(metrics.get("link", {}))
    faults = link.pop("faults", None)
    print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in link.items()))
    _print_faults(faults)
    return 0


def _warn_law(args, cfg) -> None:
    """A session runs the sampled scheme: say so when the config's law (21) will not track there."""
    from .hil import law_warning
    warning = law_warning(cfg, args.config)
    if warning:
        print(f"hemsmc: warning: {warning}", file=sys.stderr)


def cmd_stream(args) -> int:
    from .report.text import realtime_line, run_line
    from .stream.run import StreamUsageError, run_stream
    mode = "qemu" if args.qemu else ("native-pty" if args.native_pty else "port")
    cfg = _load(args)
    _warn_law(args, cfg)
    plant = _plant(args, cfg)
    wrap = _fault_wrapper(args)
    with _claim(args, cfg.hash()) as claim:
        try:
            m = run_stream(cfg, Path(args.out), mode, args.port, args.reference, not args.no_figures,
                           periods=args.periods, wrap=wrap, case=Path(args.config).stem, plant=plant)
        except StreamUsageError as exc:
            raise UsageError(str(exc)) from None
        if "max_rel_err_settled" in m:
            print(run_line(m))
        print(realtime_line(m))
        _print_faults(m["link"].get("faults"))
        print(claim.wrote_line())
    faults = m["overruns"] or m["reference_underruns"] or m["telemetry_lost"] or m["ended_by"] != "done"
    return 1 if faults else 0


# what identify measures (on a real stage with --port): replaced only with --force
MEASURED = ("loops.csv", "excite")


def cmd_identify(args) -> int:
    from .fit import FitInputError
    from .identify import identify, load_excitation
    from .stream.run import StreamUsageError
    mode = "qemu" if args.qemu else ("native-pty" if args.native_pty else "port")
    cfg = _load(args)
    plant = _plant(args, cfg)
    excitation = load_excitation(Path(args.excitation) if args.excitation else None)
    with _claim(args, cfg.hash(), measured=MEASURED) as claim:
        try:
            summary = identify(cfg, Path(args.out), mode, args.port, excitation, args.fit, args.verify,
                               plant=plant, nodes=args.nodes, wrap=_fault_wrapper(args),
                               switching=args.switching)
        except (StreamUsageError, FitInputError) as exc:
            raise UsageError(str(exc)) from None
        print("fitted: " + ", ".join(f"{k} = {v:.6g}" for k, v in summary["fit"]["values"].items())
              + (f"; poorly determined: {', '.join(summary['fit']['poorly_determined'])}"
                 if summary["fit"]["poorly_determined"] else "; every key determined"))
        print(claim.wrote_line())
    return 0


FORWARD_COLUMNS = ("t", "E", "eps_mat", "P")


def cmd_forward(args) -> int:
    from hemsmc.codegen.science.model import plant_model, prepared_state
    cfg = _load(args)
    if not 0 < args.dt <= FORWARD_MAX_DT:
        raise UsageError(f"--dt {args.dt!r}: must be > 0 and <= {FORWARD_MAX_DT:g} (s)")
    columns = [c.strip() for c in args.output.split(",")]
    for c in columns:
        if c not in FORWARD_COLUMNS:
            raise UsageError(f"--output {args.output!r}: column {c!r} unknown; allowed: {', '.join(FORWARD_COLUMNS)}")
    check_out_file(Path(args.out))
    fields = read_field_csv(Path(args.field), (cfg.dac.field_min, cfg.dac.field_max))
    model = plant_model(cfg)
    outputs = tuple(c for c in columns if c in ("eps_mat", "P"))
    values, _ = model.forward_outputs(fields, args.dt, prepared_state(model, cfg), outputs)
    if not all(np.all(np.isfinite(values[c])) for c in outputs):
        raise UsageError(f"--dt {args.dt!r}: the forward model gave a non-finite result; nothing written")
    values.update(t=args.dt * np.arange(1, len(fields) + 1), E=fields)
    write_text_atomic(Path(args.out), ",".join(columns) + "\n" + "".join(
        ",".join(repr(v) for v in row) + "\n" for row in zip(*(values[c].tolist() for c in columns))))
    print(f"wrote {args.out}: {len(fields)} rows of {', '.join(columns)}")
    return 0


FORWARD_MAX_DT = 1.0


def read_field_csv(path: Path, field_range: tuple[float, float] | None = None) -> np.ndarray:
    """One column of fields in V/m, one row per step. Lines before the first number are headers;
    blank lines and lines starting with '#' are skipped anywhere. field_range: the allowed fields."""
    lines = read_text(path, "--field").splitlines()
    values, started = [], False
    for n, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        try:
            v = float(text.split(",")[0])
        except ValueError:
            if started:
                raise UsageError(f"--field {path}:{n}: {text!r} is not a number (V/m)") from None
            continue
        if not np.isfinite(v):
            raise UsageError(f"--field {path}:{n}: {text!r} must be a finite field (V/m)")
        if field_range and not field_range[0] <= v <= field_range[1]:
            raise UsageError(f"--field {path}:{n}: {v:g} V/m must lie in the config's field range "
                             f"[{field_range[0]:g}, {field_range[1]:g}] V/m (dac.field_min, dac.field_max)")
        values.append(v)
        started = True
    if not values:
        raise UsageError(f"--field {path}: holds no field values (one number per line, V/m)")
    return np.array(values)


def cmd_fit(args) -> int:
    from .fit import FitInputError
    from .fit.command import run
    cfg = _load(args)
    with _claim(args, cfg.hash()) as claim:
        try:
            run(args, cfg)
        except FitInputError as exc:
            raise UsageError(str(exc)) from None
        print(claim.wrote_line())
    return 0


def cmd_plot(args) -> int:
    from .log import read_log
    from .plots import NEEDS_METRICS, plot_run
    run_dir = Path(args.dir)
    if not (run_dir / "log.csv").is_file():
        raise UsageError(f"{run_dir}: no log.csv there")
    try:
        read_log(run_dir / "log.csv")         # a bad log is refused before anything is said or drawn
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    if not (run_dir / "metrics.json").exists():
        print(f"hemsmc: {run_dir}: no metrics.json there: the figures are drawn without "
              f"{', '.join(NEEDS_METRICS)}", file=sys.stderr)
    from .outdir import add_files
    paths = plot_run(run_dir)
    add_files(run_dir, [p.name for p in paths])       # the run's own figures, should --force remove the run
    for p in paths:
        print(p)
    return 0


def cmd_calibrate(args) -> int:
    from .calibrate import calibrate_e_max
    from .engines import ENGINES
    from .plots import plot_run
    cfg = _load(args)
    out = Path(args.out)
    if not (np.isfinite(args.margin) and 0 <= args.margin <= 10):
        raise UsageError(f"--margin {args.margin!r}: must be >= 0 and <= 10 (relative)")
    if not 1 <= args.max_iter <= 1000:
        raise UsageError(f"--max-iter {args.max_iter}: must be >= 1 and <= 1000")
    if args.start is not None and not (np.isfinite(args.start) and 0 < args.start <= 1e6):
        raise UsageError(f"--start {args.start!r}: must be > 0 and <= 1e+06 (1/s), as controller.e_max")
    engine = ENGINES[args.engine]()
    engine.plant = _plant(args, cfg)
    with _claim(args, cfg.hash()) as claim:
        result = calibrate_e_max(cfg, engine, out, args.scheme, margin=args.margin,
                                 max_iter=args.max_iter, start=args.start, case=Path(args.config).stem)
        result.pop("metrics")
        result.pop("config")
        (out / "calibration.json").write_text(json.dumps(result, indent=2) + "\n")
        with phase(f"figures of {out.name}"):
            plot_run(out)
        print(f"e_max = {result['e_max']:.6g} after {len(result['iterations'])} iteration(s)"
              f"{'' if result['converged'] else ' (NOT converged)'}; see {out / 'calibration.json'}")
        print(claim.wrote_line())
    return 0 if result["converged"] else 1


# the experiment's comparison section: base config and compare spec (shipped names)
DEFAULT_COMPARE = ("fast12_case1", "compare_short")


def cmd_experiment(args) -> int:
    from .experiment import run_experiment
    cases = {}
    for text in args.case or ["case1=paper_case1", "case2=paper_case2"]:
        name, sep, path = text.partition("=")
        if not sep or not name or not path:
            raise UsageError(f"--case {text!r}: must be NAME=CONFIG.toml")
        cases[name] = config_mod.resolve(path)
    from .engines import ENGINES
    out = Path(args.out)
    hashes = {name: config_mod.load(path, args.set).hash() for name, path in cases.items()}
    compare = None
    if not args.no_compare:
        from .experiment import CompareStep
        compare = CompareStep(config_mod.resolve(args.compare_config),
                              config_mod.resolve(args.compare_spec, "--compare-spec"), args.workers)
        hashes["compare"] = config_mod.load(compare.base, args.set).hash()
    with _claim(args, hashes):
        run_experiment(cases, out, ENGINES[args.engine](), floor_bits=tuple(args.bits), overrides=args.set,
                       html=not args.no_html, compare=compare)
    print(f"report: {out / 'summary.md'}" + ("" if args.no_html else f" (one file to share: {out / 'summary.html'})")
          + f"; numbers: {out / 'summary.json'}; README tables: {out / 'results.md'}")
    return 0


def cmd_configs(args) -> int:
    shipped = config_mod.shipped_configs()
    if args.copy:
        name, dest = args.copy
        if name.removesuffix(".toml") not in shipped:
            raise UsageError(f"--copy {name}: not a shipped config; shipped: {', '.join(shipped)}")
        src = shipped[name.removesuffix(".toml")]
        dest = Path(dest)
        target = dest / src.name if dest.is_dir() else dest
        if target.exists():
            raise UsageError(f"--copy {name} {dest}: {target} exists; remove it or name another file")
        if not target.parent.is_dir():
            raise UsageError(f"--copy {name} {dest}: {target.parent} is not a directory (DEST: an existing "
                             f"directory, or a new file in one)")
        try:
            target.write_bytes(src.read_bytes())
        except OSError as exc:
            raise UsageError(f"--copy {name} {dest}: cannot write {target} ({exc.strerror})") from None
        print(f"wrote {target}")
        return 0
    width = max(len(n) for n in shipped)
    for name, path in shipped.items():
        print(f"{name:<{width}}  {config_mod.describe(path)}")
    return 0


def cmd_sweep(args) -> int:
    from .sweep.run import SWEEP_OUTPUTS, run_sweep
    plant = _plant(args, _load(args))
    # resume: a sweep's own outputs stay, sweep.json decides (another spec or base config: --force)
    with _claim(args, None, resume=True, own=SWEEP_OUTPUTS, identity={}):
        run_sweep(args.config, args.set, args.spec, Path(args.out), scheduler=args.scheduler,
                  workers=args.workers, samples=args.samples, force=args.force,
                  plant=plant.config if plant else None)
    return 0


def cmd_tune(args) -> int:
    from .tune import tune
    cfg = _load(args)
    report = tune(cfg, args.law, Path(args.out), log=lambda text: print(text, file=sys.stderr),
                  plant=_plant(args, cfg))
    if not report["found"]:
        print(f"tune: no gains held the robustness constraint in {report['runs']} runs; see "
              f"{Path(args.out) / 'tune_report.json'}")
        return 1
    print(f"tune: {args.law} kp = {report['kp']:.4g}, ki = {report['ki']:.4g} 1/s (ki T = {report['ki_t']:.4g}): "
          f"settled error {100 * report['rms_range_err_settled']:.3f} % rms / "
          f"{100 * report['max_range_err_settled']:.3f} % max of range; at loop gain x0.7 / x1.3 "
          + " / ".join(f"{100 * r['rms']:.3f} %" for r in report["robust"].values())
          + f" rms; {report['runs']} runs in {report['wall_s']:.0f} s")
    print(f"wrote {Path(args.out) / 'tuned.toml'} and tune_report.json")
    return 0


def cmd_compare(args) -> int:
    from .sweep.compare import run_compare
    plant = _plant(args, _load(args))
    counts = run_compare(args.config, args.set, args.spec, Path(args.out), scheduler=args.scheduler,
                         workers=args.workers, force=args.force, plant_config=plant.config if plant else None)
    print(f"compare: {counts['ok']} runs ok, {counts['failed']} failed; report {Path(args.out) / 'summary.md'}")
    return 0 if not counts["failed"] else 1


def _add_compare_parser(sub) -> None:
    p = sub.add_parser("compare", help="compare laws x references x rates x plants on dask (tuned PI baselines "
                                       "first) -> results.csv, summary.md with the table, figures")
    _add_config(p)
    _add_plant(p)
    p.add_argument("--spec", required=True, help="compare spec TOML (see configs/compare_case1.toml)")
    p.add_argument("--out", required=True, help="output directory (rerun on it to resume)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the cores)")
    p.add_argument("--force", action="store_true", help="start over in an --out of another spec or base config")
    p.set_defaults(func=cmd_compare)


def _add_identify_parser(sub) -> None:
    from .identify import DEFAULT_KEYS
    p = sub.add_parser("identify", help="excite the actuator open loop through the firmware, record its loops, "
                                        "fit -> loops.csv, fitted.toml, fit_report.json (--verify: both closed loops)")
    _add_config(p)
    _add_out(p, force_also="; also replace measured data (loops.csv, excite/)")
    _add_link(p, "build the MCU image (its virtual actuator the plant) and run it on QEMU")
    _add_plant(p)
    p.add_argument("--excitation", metavar="SPEC.toml", help="[excitation] frequencies, cycles, decay, center, "
                   "amplitude, step (default: 10 and 2 Hz, 3 cycles each, from 95 %% of the DAC's range to 30 %%)")
    p.add_argument("--fit", default=DEFAULT_KEYS, metavar="KEY[,KEY...]", help=f"keys to fit (default {DEFAULT_KEYS})")
    p.add_argument("--nodes", metavar="FcxEI", help="quadrature of the fit (default 16x16), as hemsmc fit")
    p.add_argument("--switching", default="90", metavar="90|180|both", help="the plant's switching mechanism "
                   "to fit, as hemsmc fit (default 90); both: fit each (DIR/fit_90/, DIR/fit_180/), and fitted.toml is "
                   "the one of the lower weighted rms residual")
    p.add_argument("--verify", action="store_true", help="then the closed loop with the start and the fitted config")
    p.set_defaults(func=cmd_identify)


def _add_tune_parser(sub) -> None:
    p = sub.add_parser("tune", help="tune a PI baseline's gains on the config's reference (robust to the "
                                    "loop's gain +-30 %%) -> tuned.toml, tune_report.json")
    _add_config(p)
    _add_plant(p)
    p.add_argument("--law", required=True, choices=("pi", "pi_feedforward"), help="the baseline to tune")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=cmd_tune)


def _summary(metrics: dict, claim) -> None:
    from .report.text import run_line
    print(run_line(metrics))
    print(claim.wrote_line())


def build_parser() -> argparse.ArgumentParser:
    from hemsmc import __version__
    parser = argparse.ArgumentParser(prog="hemsmc", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"hemsmc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="closed loop on the numpy reference: log, metrics, figures")
    _add_run_args(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("generate", help="render the C99 firmware core for a config")
    _add_config(p)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--bits", type=int, default=None, help="DAC width m (as --set dac.bits=M)")
    p.add_argument("--real", choices=("float", "double"), default=None,
                   help="real type of the core (as --set firmware.real=...)")
    p.add_argument("--with-plant", action="store_true",
                   help="also emit the simulated plant and closed loop of the host build")
    p.add_argument("--target", choices=("mps2-an386", "stm32f405"), default=None,
                   help="emit a buildable firmware tree for a board (core, firmware, board files, Makefile)")
    p.add_argument("--board", default=None, metavar="NAME|PROFILE.toml",
                   help="the stm32f405 board: discovery, netduinoplus2 (default, the board QEMU models) or a "
                        "board profile file (docs/boards.md)")
    p.add_argument("--prefix", default="hemsmc", metavar="NAME",
                   help="name the generated files, functions, types and macros NAME_ (NAME_core.c, NAME_update, "
                        "NAME_N_NODES) instead of hemsmc_: cores of two configs in one image (default: hemsmc)")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("run", help="native closed loop: generate, compile (cached), run; log, metrics, figures")
    _add_run_args(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("hil", help="HIL session: the firmware's controller on a target, the plant here")
    _add_run_args(p, hil=True)
    _add_link(p, "build the MCU image and run it on QEMU (board: --target)")
    p.add_argument("--target", choices=("mps2-an386", "stm32f405"), default="mps2-an386",
                   help="board of --qemu: mps2-an386 (default) or stm32f405 (QEMU netduinoplus2)")
    p.set_defaults(func=cmd_hil)

    p = sub.add_parser("stream", help="real-time run: the firmware closes the loop on its own timer, "
                                      "the host streams the reference and logs the telemetry")
    _add_config(p)
    _add_plant(p)
    _add_out(p)
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--reference", choices=("stream", "target", "table"), default=None,
                   help="stream the reference from here, generate it on the target from [reference], or "
                        "upload one period of it as a wave table that the target plays looped "
                        "(realtime.table entries; default: realtime.reference of the config)")
    p.add_argument("--periods", type=int, default=None,
                   help="control periods to run (default: the config's run, simulation.steps / control_period)")
    _add_link(p, "build the MCU image and run it on QEMU mps2-an386")
    p.set_defaults(func=cmd_stream)

    p = sub.add_parser("forward", help="forward model eps_mat for a field sequence")
    _add_config(p)
    p.add_argument("--field", required=True, help="CSV, one field (V/m) per line; header lines allowed")
    p.add_argument("--dt", required=True, type=float, help="time step (s)")
    p.add_argument("--out", required=True, help="output CSV: a header of the columns, one row per step")
    p.add_argument("--output", default="eps_mat", metavar="COL[,COL...]",
                   help="columns to write, of t (end of the step, s), E (V/m), eps_mat, P (C/m^2); "
                        "default eps_mat")
    p.set_defaults(func=cmd_forward)

    p = sub.add_parser("fit", help="fit config keys of the HEM to measured loops (t, E, eps and/or P)")
    _add_config(p)
    from .fit.command import add_arguments as add_fit_arguments
    add_fit_arguments(p)
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("plot", help="redraw the figures of a run directory from its log.csv")
    p.add_argument("dir", help="a run directory: its log.csv (and metrics.json, for titles and bounds)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("calibrate", help="find e_max by re-running until b*max|e| <= e_max")
    _add_config(p)
    _add_plant(p)
    _add_scheme(p)
    _add_out(p, "output directory (last run + calibration.json)")
    p.add_argument("--margin", type=float, default=0.02,
                   help="relative margin on the measured bound for the next e_max (default %(default)s)")
    p.add_argument("--max-iter", type=int, default=10,
                   help="runs at most; not converged after them: exit status 1 (default %(default)s)")
    p.add_argument("--start", type=float, default=None, help="first e_max (default: the config's)")
    _add_engine(p)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("experiment", help="the paper's experiment: both cases, calibrated e_max, "
                                          "sampled loop, DAC floor; figures and summary.md")
    _add_out(p)
    p.add_argument("--case", action="append", metavar="NAME=CONFIG",
                   help="a case (repeatable; default case1=paper_case1, case2=paper_case2)")
    _add_engine(p)
    p.add_argument("--bits", type=int, nargs="+", default=[6, 8, 10, 12],
                   help="DAC widths m of the floor study (default 6 8 10 12; the widest and 16 also at 10 kHz)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a value in every case's config")
    p.add_argument("--no-html", action="store_true", help="skip summary.html (the report with figures inlined)")
    p.add_argument("--compare-config", default=DEFAULT_COMPARE[0],
                   help=f"base config of the comparison section (default {DEFAULT_COMPARE[0]})")
    p.add_argument("--compare-spec", default=DEFAULT_COMPARE[1],
                   help=f"compare spec of the comparison section (default {DEFAULT_COMPARE[1]}: four laws x "
                        f"four references at 10 kHz, two tunes)")
    p.add_argument("--workers", type=int, default=2, help="dask workers of the comparison (default 2)")
    p.add_argument("--no-compare", action="store_true", help="skip the comparison section")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("configs", help="list the shipped configs, or copy one out for editing")
    p.add_argument("--copy", nargs=2, metavar=("NAME", "DEST"),
                   help="copy shipped config NAME to DEST (a directory or a new file name)")
    p.set_defaults(func=cmd_configs)

    p = sub.add_parser("sweep", help="robustness sweep on dask: one run per sample -> results.csv, summary.md")
    _add_config(p)
    _add_plant(p)
    p.add_argument("--spec", required=True, help="sweep spec TOML (see configs/sweep_case1_densities.toml)")
    p.add_argument("--out", required=True, help="output directory (rerun on it to resume)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler, e.g. tcp://host:8786 "
                                                          "(default: a LocalCluster)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the cores)")
    p.add_argument("--samples", type=int, help="sample count (overrides the spec's)")
    p.add_argument("--force", action="store_true", help="start over in an --out of another spec or base config "
                                                        "(or of another command's outputs, removing those)")
    p.set_defaults(func=cmd_sweep)
    _add_tune_parser(sub)
    _add_identify_parser(sub)
    _add_compare_parser(sub)
    return parser


_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """`--dt -1e-4` as `--dt=-1e-4`: argparse takes '-1e-4' for an option (only '-1' and '-.5' pass)."""
    takes_value = set()
    for p in [parser] + [c for a in parser._actions if isinstance(a, argparse._SubParsersAction)
                         for c in a.choices.values()]:
        takes_value |= {o for a in p._actions if a.nargs != 0 for o in a.option_strings}
    out = []
    for arg in argv:
        if out and out[-1] in takes_value and _NUMBER.match(arg):
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def _add_link(p: argparse.ArgumentParser, qemu_help: str) -> None:
    """Where the firmware runs (one of --port, --qemu, --native-pty) and --faults on its link."""
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", metavar="URL",
                       help="anything serial.serial_for_url opens: /dev/ttyUSB0, socket://host:port, rfc2217://...")
    where.add_argument("--qemu", action="store_true", help=qemu_help)
    where.add_argument("--native-pty", action="store_true", help="run the host build on a pseudo-terminal")
    from .link.faults import HELP
    p.add_argument("--faults", metavar="corrupt=P,drop=P,dup=P,delay=S,seed=N", default=None, help=HELP)


def _print_faults(faults: dict | None) -> None:
    """The --faults line: what was injected, recovered (and, for a stream, lost)."""
    if faults:
        print("faults injected " + json.dumps(faults["injected"]) + ", recovered " + json.dumps(faults["recovered"])
              + (", lost " + json.dumps(faults["lost"]) if "lost" in faults else ""))


def _fault_wrapper(args):
    """The port wrapper of --faults (None without it), validated against the config's link.timeout."""
    if args.faults is None:
        return None
    from .link.faults import FaultInjection, FaultSpecError, parse_faults
    try:
        return FaultInjection(parse_faults(args.faults, _load(args).link.timeout))
    except FaultSpecError as exc:
        raise UsageError(str(exc)) from None


def _say(exc: BaseException, text: str | None = None) -> None:
    """One line on stderr: the message and its notes (e.g. where the partial log is)."""
    text = "; ".join([" ".join((str(exc) if text is None else text).split()), *getattr(exc, "__notes__", [])])
    print(f"hemsmc: {text}".encode("utf-8", "backslashreplace").decode("utf-8"), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:                      # bare `hemsmc`: what it can do
        parser.print_help()
        return 0
    args = parser.parse_args(_join_negative_values(parser, argv))
    try:
        with stop_signals_raise():
            return args.func(args)
    except (ConfigError, InputError, BuildError, LinkError, ProtocolError, ConnectionError) as exc:
        _say(exc)
        return 2
    except (KeyboardInterrupt, Terminated) as exc:
        _say(exc, "interrupted" if isinstance(exc, KeyboardInterrupt) else f"stopped by {exc}")
        return exit_status(exc)
    except (ArithmeticError, ValueError, MemoryError, RecursionError) as exc:
        # what no up-front check caught: the inputs could not be computed; one line, status 2
        if os.environ.get("HEMSMC_TRACEBACK"):
            raise
        _say(exc, f"cannot compute with these inputs ({type(exc).__name__}: {exc}); nothing written")
        return 2


if __name__ == "__main__":
    sys.exit(main())
