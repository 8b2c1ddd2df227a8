"""`farm <command>`: each module in farm/commands/ adds one subcommand.

A command module defines `NAME`, `HELP`, `add_arguments(parser)` and `run(args) -> int`.
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from pathlib import Path

# Before torch is imported by any command: OpenMP threads that wait for work sleep instead of
# spinning, so training beside generation or evaluation does not burn the cores it waits for.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import farm.commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="farm", description="HPT simulation data and evaluation farm")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(farm.commands.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"farm.commands.{info.name}")
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        check_out_is_a_directory(getattr(args, "out", None))
        return int(args._run(args) or 0)
    except (KeyError, ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, PermissionError,
            ImportError, ConnectionError) as exc:
        # User errors: one clear line, no traceback.
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        print(f"farm {args.command}: error: {message}", file=sys.stderr)
        return 2
    except Exception as exc:
        if not _no_space(exc):
            raise
        where = getattr(exc, "filename", None) or getattr(args, "out", None) or "the output directory"
        why = getattr(exc, "strerror", None) or exc
        print(f"farm {args.command}: error: no space left on {where} ({why}); free some space or use another "
              "output directory, then run the same command again", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"farm {args.command}: interrupted; run the same command again to continue", file=sys.stderr)
        return 130


def _no_space(exc: BaseException) -> bool:
    """Whether `exc` says the disk (or quota) is full: an OSError with that errno, or the error of a
    library that writes through its own code (safetensors, torch.save) quoting the OS's message."""
    from generators.dataset import NO_SPACE_ERRNOS

    if isinstance(exc, OSError) and exc.errno is not None:
        return exc.errno in NO_SPACE_ERRNOS
    return any(os.strerror(code) in str(exc) for code in NO_SPACE_ERRNOS)


def check_out_is_a_directory(out) -> None:
    """Every command's --out names a directory: one that is a file (or lies under one) is refused
    before the command starts."""
    if out is None:
        return
    path = Path(out)
    blocking = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        what = "is a file" if blocking == path else f"lies under {blocking}, which is a file"
        raise NotADirectoryError(f"--out {out} {what}, not a directory; pass a directory path "
                                 "(new or existing)")


if __name__ == "__main__":
    raise SystemExit(main())
