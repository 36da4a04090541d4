"""The ``dvstear`` command."""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Sequence

from dvstear import __version__
from dvstear.cli import app, calibrate, demo, evaluate, kinematics, play, record, sim, study
from dvstear.cli.common import UsageError
from dvstear.errors import DvstearError

# Options whose values may start with "-" (negative numbers); argparse would take them for flags.
_VALUE_OPTIONS = ("--joints", "--pose", "--seed")


def _join_negative_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in _VALUE_OPTIONS and i + 1 < len(argv):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dvstear",
        description="dV-STEAR: record expert dVRK demonstrations in the task frame and replay them as AR ghosts.",
    )
    parser.add_argument("--version", action="version", version=f"dvstear {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and details")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    kinematics.add_parser(sub)
    sim.add_parser(sub)
    calibrate.add_parsers(sub)
    record.add_parsers(sub)
    play.add_parsers(sub)
    demo.add_parser(sub)
    evaluate.add_parser(sub)
    study.add_parser(sub)
    app.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    args = parser.parse_args(args_list)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    for key, value in vars(args).items():
        # every number given on the command line is a number we can use (float() accepts "nan" and "inf")
        if isinstance(value, float) and not math.isfinite(value):
            sys.stderr.write(f"dvstear: error: --{key.replace('_', '-')}: {value} is not a usable number\n")
            return 2
    try:
        return int(args.func(args))
    except UsageError as exc:
        parser.exit(2, f"dvstear: error: {exc}\n")
    except DvstearError as exc:
        sys.stderr.write(f"dvstear: error: {exc}\n")
        # an estimate no dVRK could produce (calibration.plausibility): 2, as a usage error
        return int(getattr(exc, "exit_code", 1))
    except BrokenPipeError:  # output piped into head & co.
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the flush at exit
        return 0
    except KeyboardInterrupt:
        sys.stderr.write("dvstear: interrupted\n")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
