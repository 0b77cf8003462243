"""Entry point of the ``camfit`` command.

Each subcommand lives in its own module ``camfit/cli/<name>.py`` that defines
``register(subparsers)``; the parser it adds sets ``func`` to a callable taking
the parsed arguments and returning the exit code.

Exit codes (stable, for scripts): 0 success; 1 the job ran but its check
failed (for example a parity or fit check); 2 bad input or usage (one-line
message on stderr naming the field); 3 an internal error (one line; the
traceback with CAMFIT_DEBUG=1).

Compiled programs are kept in JAX's persistent cache (``camfit/_compile_cache.py``), so a second
run of a command compiles nothing; ``--no-cache`` / ``CAMFIT_NO_CACHE=1`` turn it off and
``--cache-dir`` / ``CAMFIT_CACHE_DIR`` move it.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import importlib.util
import os
import sys

from .._compile_cache import (cache_disabled_by_env, disable_persistent_cache, enable_persistent_cache, set_tier_up,
                              use_fast_compile)

SUBCOMMANDS = ("demo", "project", "fit", "synth", "calibrate", "board", "mesh", "report", "bench", "display")

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class InputError(Exception):
    """Bad input to a subcommand; the message is one sentence naming the field."""


@contextlib.contextmanager
def output_errors(path, option: str = "-o"):
    """Writing a command's output at ``path`` (its ``option``): an OSError becomes an InputError naming the
    option and the file, so a missing folder or a read-only target is bad input, not a bare errno."""
    try:
        yield
    except OSError as err:
        target = err.filename if err.filename is not None else path
        why = err.strerror or type(err).__name__
        raise InputError(f"option `{option}`: cannot write {str(target)!r} ({why}).") from None


def _command_of(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option or ``--cache-dir``'s value), if known."""
    rest = iter(argv)
    for a in rest:
        if a == "--cache-dir":
            next(rest, None)
        elif not a.startswith("-"):
            return a if a in SUBCOMMANDS else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``only`` (one command's run need not import the others' modules,
    some of which import OpenCV)."""
    parser = argparse.ArgumentParser(
        prog="camfit",
        description="Differentiable camera models and camera fitting (LaValle ch. 3, matched to OpenCV).",
    )
    parser.add_argument("--no-cache", action="store_true",
                        help="do not keep compiled programs between runs (also: CAMFIT_NO_CACHE=1)")
    parser.add_argument("--cache-dir", metavar="DIR", dest="main_cache_dir",   # not a subcommand's --cache-dir
                        help="where to keep compiled programs (default: $CAMFIT_CACHE_DIR or ~/.cache/camfit/jax)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS if only is None else (only,):
        modname = f"camfit.cli.{name}"
        if importlib.util.find_spec(modname) is None:
            continue
        importlib.import_module(modname).register(sub)
    return parser


def main(argv: list[str] | None = None, *, own_process: bool = False) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command and return its exit code. ``own_process``: the
    process ends with the command (``entry``), so a one-shot command may turn off the garbage collector; called as
    a function (tests, scripts) it leaves the garbage collector as it is."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    if args.command != "bench":   # one-shot jobs: compile quickly (the benchmarks keep XLA's defaults)
        use_fast_compile()
        if own_process:
            # and without Python's cyclic garbage collector: JAX's tracing makes many young objects, and the
            # collections over them are a large part of a short command (BENCHMARKS.md). The
            # process ends with the command; the benchmarks keep the collector.
            gc.disable()
    if args.no_cache or cache_disabled_by_env():
        disable_persistent_cache()   # ``import camfit`` turned it on
    else:
        enable_persistent_cache(args.main_cache_dir)
    tier_up = set_tier_up(args.command == "bench")   # a one-shot job never compiles a program again to run faster
    try:
        return int(args.func(args) or 0)
    except InputError as err:
        print(f"camfit {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ValueError, OSError) as err:
        print(f"camfit {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"camfit {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the one place that turns a crash into one line
        if os.environ.get("CAMFIT_DEBUG"):
            raise
        print(f"camfit {args.command}: internal error: {type(err).__name__}: {err} "
              "(set CAMFIT_DEBUG=1 for the traceback)", file=sys.stderr)
        return 3
    finally:
        set_tier_up(tier_up)      # called as a function: the caller's setting again


def entry() -> None:
    """The ``camfit`` command: ``main``, then the process ends without Python's finalisation, whose teardown of
    XLA's compiled programs and thread pools would only delay the exit (BENCHMARKS.md). Everything a command
    writes is closed before ``main`` returns."""
    rc = main(own_process=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    entry()
