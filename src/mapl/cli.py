"""The ``mapl`` command: one subcommand per job, each defined next to the code it drives."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from mapl.errors import MaplError

# Modules exposing ``register(subparsers)``; each adds its own subcommands with ``set_defaults(func=...)``.
SUBCOMMAND_MODULES = (
    "mapl.training.cli",
    "mapl.eval.cli",
    "mapl.trajectories.cli",
    "mapl.teachers.cli",
    "mapl.store.cli",
    "mapl.dev.cli",
    "mapl.eval.accuracy",
    "mapl.sweep.cli",
    "mapl.report.cli",
    "mapl.video.cli",
    "mapl.export.cli",
    "mapl.demo",
    "mapl.ui.cli",
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="mapl",
        description=(
            "MAPL: teach a Unitree Go2 to walk from natural-language objectives. "
            "Simulation on MuJoCo (CPU), PPO from RSL-RL, preferences from an LLM or an offline rule teacher."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'mapl SUBCOMMAND --help' for the options of each subcommand.",
    )
    subparsers = parser.add_subparsers(title="subcommands", metavar="SUBCOMMAND")
    for module_name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:  # a subsystem not present in this build
            if exc.name and (module_name == exc.name or module_name.startswith(exc.name + ".")):
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MaplError as exc:
        print(f"mapl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mapl: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug or an input nobody checked: still one line, the traceback on request
        if os.environ.get("MAPL_DEBUG"):
            raise
        reason = " ".join(str(exc).split())[:300]
        print(f"mapl: error: unexpected {type(exc).__name__}: {reason} (set MAPL_DEBUG=1 for the traceback)",
              file=sys.stderr)  # fmt: skip
        return 1


if __name__ == "__main__":
    sys.exit(main())
