"""`rd-jax <command>` / `python -m rd_jax <command>`: one entry point for every job.

Each command is a thin adapter in its own module of this package: `add_arguments(parser)`
declares its options, `run(args)` parses them, calls the Python API (rd_jax.api, or the one
library function of a command the API does not cover) and prints. A UserError from below
becomes one `error:` line and exit status 2. Modules are imported only when their command
runs, so `--help` stays fast. A new command is one entry below plus its module. Warnings
from below are printed as one `warning:` line each (a rd_jax.errors.Note as `note:`).

Signals: Ctrl-C (SIGINT) prints `interrupted` and exits 130, SIGTERM prints `terminated` and
exits 143, both after the interrupted work is let go (files being written are discarded by
rd_jax.data.files); before this module's main runs (`python -m rd_jax` while it imports) the
same lines come from the early handlers rd_jax/__init__.py installs. A command that writes into an --out
folder (LOCKED_OUTPUTS) holds an exclusive lock on it while it runs; a second one is refused.
"""
from __future__ import annotations

import _thread
import argparse
import contextlib
import importlib
import os
import pathlib
import signal
import sys
import threading
import warnings

from rd_jax.data import files
from rd_jax.errors import CheckpointError, Note, UserError

# command -> (module, one-line help)
COMMANDS = {
    "preprocess": ("rd_jax.cli.preprocess", "turn an AIST++ tree into a training cache"),
    "convert": ("rd_jax.cli.convert", "convert between AIST++ .pkl, 219-D .npy and joints .npy"),
    "evaluate": ("rd_jax.cli.evaluate", "score generated dances under a named protocol"),
    "evaluate-longterm": ("rd_jax.cli.evaluate_longterm", "FID_k over time for long generated dances"),
    "train": ("rd_jax.cli.train", "train a model on a preprocessed cache"),
    "generate": ("rd_jax.cli.generate", "generate dances for music files from a checkpoint"),
    "synthdance": ("rd_jax.cli.synthdance", "write the procedural SynthDance dataset in AIST++ format"),
    "demo": ("rd_jax.cli.demo", "generate 30 s of dance with the bundled model"),
    "import-release": ("rd_jax.cli.import_release", "the authors' released checkpoint as a workdir, without torch"),
}

INTERRUPTED = 130  # exit status after Ctrl-C (128 + SIGINT)
TERMINATED = 143   # exit status after SIGTERM (128 + SIGTERM)
# command -> its argument naming the output folder it writes into, locked while it runs
LOCKED_OUTPUTS = {"generate": "out", "demo": "out"}


_TERMINATED = threading.Event()  # set by the SIGTERM handler
_UNFINISHED_READS = threading.Event()  # a CheckpointError ended the command (see run)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C, so that everything that cleans up after an interrupt
    (temporary files, progress bars, worker pools) does so after a SIGTERM too."""


@contextlib.contextmanager
def signals_as_interrupts():
    """SIGINT raises KeyboardInterrupt (unless it was ignored by whoever started us) and SIGTERM
    raises Terminated for the block, in the main thread; the previous handlers come back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum, frame):
        _TERMINATED.set()  # remembered: a re-delivered interrupt (interrupts_never_swallowed) is plain
        raise Terminated()

    previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, terminate)}
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def program_name() -> str:
    """How the user started us: the `rd-jax` console script, else `python -m rd_jax`."""
    return "rd-jax" if pathlib.Path(sys.argv[0]).name == "rd-jax" else "python -m rd_jax"


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=program_name(), description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name, (module, help_text) in commands.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _print_warning(message, category, filename, lineno, file=None, line=None):
    """warnings.showwarning for the commands: the message alone, not the source line (a Note as `note:`)."""
    kind = "note" if issubclass(category, Note) else "warning"
    print(f"{kind}: {message}", file=sys.stderr if file is None else file)


@contextlib.contextmanager
def interrupts_never_swallowed():
    """Deliver again a Ctrl-C that Python could not raise where it landed.

    Python raises KeyboardInterrupt at whatever bytecode runs when SIGINT arrives; inside a
    garbage-collector callback (JAX registers one) or a __del__ it is printed as "Exception
    ignored in ..." and dropped, and the command would run on to its end. Here such an
    interrupt is not printed but raised again in the main thread 50 ms later.
    """
    previous, deliveries = sys.unraisablehook, []

    def hook(unraisable):
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            # A moment later, so that it is not raised in this hook (and dropped) again.
            deliveries.append(threading.Timer(0.05, _thread.interrupt_main))
            deliveries[-1].daemon = True
            deliveries[-1].start()
        else:
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        if sys.unraisablehook is hook:  # else a hook installed since wraps this one: it stays
            sys.unraisablehook = previous
        for delivery in deliveries:  # so it is raised here, inside main's try, at the latest
            delivery.join()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints usage / the command list and exits
        return 2
    name, rest = argv[0], argv[1:]
    _TERMINATED.clear()
    try:
        with signals_as_interrupts(), warnings.catch_warnings(), interrupts_never_swallowed():
            warnings.showwarning = _print_warning
            module = importlib.import_module(COMMANDS[name][0])
            command_parser = argparse.ArgumentParser(prog=f"{program_name()} {name}",
                                                     description=COMMANDS[name][1])
            module.add_arguments(command_parser)
            args = command_parser.parse_args(rest)
            output = getattr(args, LOCKED_OUTPUTS[name]) if name in LOCKED_OUTPUTS else None
            with contextlib.nullcontext() if output is None else files.output_folder_lock(output):
                return int(module.run(args) or 0)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        if isinstance(error, CheckpointError):
            _UNFINISHED_READS.set()
        return 2
    except OSError as error:  # a path the system refuses (unwritable, a file where a folder goes): one line
        if error.filename is None:
            raise
        print(f"error: {error.filename}: {error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: files being written are discarded (rd_jax.data.files)
        pass  # reported below, after the interrupted work (and its progress bars) is let go
    terminated = _TERMINATED.is_set()
    print("terminated" if terminated else "interrupted", file=sys.stderr)
    return TERMINATED if terminated else INTERRUPTED


def run() -> None:
    """The process entry point (`python -m rd_jax`, the `rd-jax` script): main(), then exit."""
    status = main()
    if status in (INTERRUPTED, TERMINATED) or _UNFINISHED_READS.is_set():
        # The interrupted computation may still run on XLA's threads, and tearing the runtime
        # down under it can crash the interpreter's exit (SIGSEGV, seen after Ctrl-C in
        # `train`); a failed checkpoint read leaves orbax's other reads unfinished, which the
        # teardown prints as tracebacks: leave without it; the atomic writers already discarded
        # their files and main's context managers released the output folder.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    raise SystemExit(status)
