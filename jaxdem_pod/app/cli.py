"""The ``jaxdem-pod`` command line.

    jaxdem-pod run CONFIG [--out DIR] [--only CASE[,CASE...]] [--set key=value ...] [--steps N]
                          [--vtk] [--resume]
    jaxdem-pod info FILE.h5
    jaxdem-pod calibrate CONFIG [--out DIR] [--set key=value ...] [--steps N] [--resume]

Input errors (an invalid config, a bad --set, an unknown --only case, a missing file) print one
line ``jaxdem-pod: error: <message>`` on stderr and exit with status 2; a simulation that blows up
prints one line (the step, the offending sphere, the partial results file) and exits with 3.
Ctrl-C exits with 130. Any other exception is a bug and propagates with its traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from jaxdem_pod.app.config import ConfigError, ExperimentConfig, load_config
from jaxdem_pod.app.errors import ExperimentBlewUp

PROG = "jaxdem-pod"
EXIT_USAGE = 2
EXIT_BLOWUP = 3
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """An input error: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``jaxdem-pod: error: ...``) instead of usage + exit."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("jaxdem-pod")
    except Exception:   # not installed as a distribution
        from jaxdem_pod import __version__
        return __version__


_EPILOG_COMMON = """\
exit status:
  0    success
  2    input error (invalid config or option, unknown case, missing file): one line on stderr
  3    a simulation blew up (non-finite values or runaway kinetic energy): one line on stderr
       with the step and the offending sphere; partial results in DIR/<name>.incomplete.h5
  130  interrupted (Ctrl-C)
The config keys, their units, defaults and ranges are documented in docs/configs.md;
experiments/*.toml are the paper's setups with every key written out."""

_SET_HELP = ("override one config key (repeatable), applied after the file is read: a dotted key "
             "(material.density=4400, time.steps=100, rom.modes=[5,10], supports.0.face=-0.19, "
             "load.group.within=0.008) or a bare key that is unique in the config (density=4400). "
             "The value is read as a TOML value (numbers, true/false, [lists], {tables}, "
             "\"strings\"), else taken as a bare string. Unknown keys are an error.")
_STEPS_HELP = ("override time.steps (the length of the main runs), applied after every --set; "
               "for quick checks (default: the config's time.steps)")
_RESUME_HELP = ("continue from the results and checkpoints in --out instead of starting over "
                "(default: start over)")
_OUT_HELP = "directory for results files (HDF5, checkpoints, VTK); created if missing (default: ./results)"


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    p = _Parser(prog=PROG, formatter_class=fmt,
                description="Discrete element simulations of bonded granular materials (YADE's\n"
                            "CPM, translations only) with a POD reduced-order mode, in JAX.",
                epilog=_EPILOG_COMMON)
    p.add_argument("--version", action="version", version=f"{PROG} {_version()}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True,
                           parser_class=_Parser)

    r = _experiment_parser(sub, "run", "experiment config file (TOML)", help="run an experiment from a TOML config",
                           description="Load CONFIG (e.g. experiments/beam_vibration.toml), apply --set and "
                                       "--steps,\nand run the experiment's cases; results go to --out.")
    r.add_argument("--only", metavar="CASE[,CASE...]", action="append", default=None,
                   help="run only these cases of the experiment (comma-separated, repeatable; "
                        "the case names are the experiment runner's, and it rejects unknown "
                        "ones) (default: all cases)")
    r.add_argument("--vtk", action="store_true",
                   help="also write VTK files of the stored displacement fields (same as "
                        "--set output.vtk=true; default: the config's output.vtk, false)")
    r.set_defaults(func=_cmd_run)

    i = sub.add_parser("info", formatter_class=fmt, help="describe a results file",
                       description="Print a summary of a results file written by 'run' or "
                                   "'calibrate'\n(its config, cases, datasets and metrics).",
                       epilog=_EPILOG_COMMON)
    i.add_argument("file", metavar="FILE.h5", help="results file (HDF5)")
    i.set_defaults(func=_cmd_info)

    c = _experiment_parser(sub, "calibrate", "calibration config file (TOML)",
                           help="calibrate material parameters (experiment = \"calibrate\")",
                           description="Load CONFIG (e.g. experiments/calibrate_beam.toml, with experiment = "
                                       "\"calibrate\"),\napply --set and --steps, and fit the [calibrate] "
                                       "parameters by gradients.")
    c.set_defaults(func=_cmd_calibrate)
    return p


def _experiment_parser(sub, name: str, config_help: str, **kw) -> argparse.ArgumentParser:
    """A command that runs a config: CONFIG, --out, --set, --steps and --resume."""
    q = sub.add_parser(name, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_EPILOG_COMMON, **kw)
    q.add_argument("config", metavar="CONFIG", help=config_help)
    q.add_argument("--out", metavar="DIR", default="./results", help=_OUT_HELP)
    q.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides", help=_SET_HELP)
    q.add_argument("--steps", metavar="N", default=None, help=_STEPS_HELP)
    q.add_argument("--resume", action="store_true", help=_RESUME_HELP)
    return q


def _load(args: argparse.Namespace, extra: Sequence[str] = ()) -> ExperimentConfig:
    overrides = list(args.overrides)
    if args.steps is not None:
        overrides.append(f"time.steps={args.steps}")
    overrides.extend(extra)
    return load_config(args.config, overrides)


def _only(values: list[str] | None) -> tuple[str, ...] | None:
    if values is None:
        return None
    cases = tuple(c.strip() for v in values for c in v.split(",") if c.strip())
    if not cases:
        raise UsageError("argument --only: expected CASE[,CASE...] (got an empty list)")
    return cases


def _raised_by_us(exc: BaseException) -> bool:
    """True if the innermost frame of ``exc``'s traceback is jaxdem_pod code: an intentional
    input check (e.g. the runner rejecting an unknown case), not a failure inside jax/numpy."""
    tb = exc.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    module = tb.tb_frame.f_globals.get("__name__", "")
    return module == "jaxdem_pod" or module.startswith("jaxdem_pod.")


def _call(fn, *args, **kwargs):
    """Call the engine; its input checks (ValueError/FileNotFoundError raised by jaxdem_pod code)
    become UsageError, everything else propagates."""
    try:
        return fn(*args, **kwargs)
    except ConfigError as e:
        raise UsageError(str(e)) from e
    except (ValueError, FileNotFoundError) as e:
        if _raised_by_us(e):
            raise UsageError(str(e)) from e
        raise


def _cmd_run(args: argparse.Namespace) -> int:
    only = _only(args.only)
    config = _load(args, ["output.vtk=true"] if args.vtk else [])
    if config.experiment == "calibrate":
        raise UsageError("experiment: 'calibrate' is run by 'jaxdem-pod calibrate', not 'run'")
    from jaxdem_pod.app.experiments import run_experiment
    _call(run_experiment, config, out_dir=Path(args.out), only=only, vtk=config.output.vtk,
          resume=bool(args.resume))
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory, not a results file")
    from jaxdem_pod.app.io import describe
    try:
        text = describe(path)
    except (OSError, ValueError, KeyError) as e:   # not an HDF5 / not a jaxdem-pod results file
        raise UsageError(f"{path}: cannot read results file ({e})") from e
    if text is not None:
        print(text)
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    config = _load(args)
    if config.experiment != "calibrate":
        raise UsageError(f"experiment: the calibrate command needs experiment = \"calibrate\" "
                         f"(got '{config.experiment}'; use 'jaxdem-pod run' for it)")
    from jaxdem_pod.app.experiments import run_experiment
    _call(run_experiment, config, out_dir=Path(args.out), resume=bool(args.resume))
    return 0


def _error(message: str, status: int = EXIT_USAGE) -> int:
    one = " ".join(part.strip() for part in str(message).splitlines() if part.strip())
    print(f"{PROG}: error: {one}", file=sys.stderr)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``jaxdem-pod`` console script; returns the exit status."""
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(None if argv is None else list(argv))
        except SystemExit as e:   # --help / --version
            return e.code if isinstance(e.code, int) else (0 if e.code is None else EXIT_USAGE)
        return int(args.func(args) or 0)
    except UsageError as e:
        return _error(str(e))
    except ConfigError as e:
        return _error(str(e))
    except ExperimentBlewUp as e:
        return _error(str(e), EXIT_BLOWUP)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
