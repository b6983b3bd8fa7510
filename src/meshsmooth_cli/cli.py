"""The ``meshsmooth`` command line: the click group, its subcommands, and the exit codes.

Exit codes: 0 success; 1 ``check`` found a threshold that fails; 2 usage error or an input that
cannot be read or has nothing to smooth (one line on stderr, no output file); 3 an internal error
(set MESHSMOOTH_DEBUG=1 for the traceback); 130 interrupted; 143 terminated (SIGTERM).
Each subcommand lives in ``commands/``; this module only maps failures to one line and a code.
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import importlib
import os
import signal
import sys
import tempfile
import threading
import traceback

import click

from .parallel import threads_setting

EXIT_USAGE = 2
EXIT_INTERNAL = 3
# the subcommands, each ``commands/NAME.py``'s ``NAME_command``, imported when it runs (scipy
# takes 0.2-0.4 s to import, which ``check`` and ``quality`` do not need), with the first line of
# its help, which ``--help`` lists without importing them (a test keeps the lines the same)
COMMANDS = {
    "check": "Check the quads or hexes of IN against thresholds: exit 0 if all hold, 1 if one fails.",
    "compare": "Smooth IN with each method (same options) and compare the results; IN is not changed.",
    "quality": "Report the quality of the quads or hexes of IN.",
    "smooth": "Smooth the free nodes of IN and write the mesh to OUT (format from OUT's extension).",
}


class _Subcommands(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """``--help``'s list, as click writes it, from ``COMMANDS`` (importing the commands for
        it took 0.5 s)."""
        limit = formatter.width - 6 - max(map(len, COMMANDS))
        rows = [(name, click.Command(name, help=line).get_short_help_str(limit))
                for name, line in sorted(COMMANDS.items())]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f".commands.{name}", __package__)
        return getattr(module, f"{name}_command")

    def resolve_command(self, ctx: click.Context, args: list[str]):
        name = args[0]
        if name in COMMANDS or name.startswith("-") or ctx.resilient_parsing:
            return super().resolve_command(ctx, args)
        # click suggests from the commands it holds, which are not imported yet
        close = difflib.get_close_matches(name, COMMANDS, n=1)
        raise click.UsageError(f"No such command {name!r}."
                               + (f" Did you mean {close[0]!r}?" if close else ""), ctx)


@click.group(cls=_Subcommands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="meshsmooth", prog_name="meshsmooth")
def cli() -> None:
    """Smooth quadrilateral and hexahedral meshes and report their quality."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """The errors a user can fix (one line, exit 2), from the modules that raise them: loaded by
    then, as an ``except`` clause asks for them only when the clauses before it did not match."""
    from .commands._common import Failure
    from .meshfile import MeshFileError

    return (MeshFileError, Failure)


def _refusals(exc: BaseException) -> tuple[type[BaseException], ...]:
    """``OSError`` where ``exc`` is one a system call raised (an errno and its words: a name too
    long, no space, a stdout that cannot be written), else nothing: an OSError made otherwise is
    a bug (exit 3, with its traceback under MESHSMOOTH_DEBUG)."""
    refused = isinstance(exc, OSError) and exc.errno is not None and bool(exc.strerror)
    return (OSError,) if refused else ()


def _stdout_gone() -> tuple[type[BaseException], ...]:
    from .commands._common import StdoutGone

    return (BrokenPipeError, StdoutGone)


# click 8.2 raises this for a group called without a command (8.1 printed the help itself)
_NO_ARGS = getattr(click.exceptions, "NoArgsIsHelpError", ())


class Terminated(BaseException):
    """SIGTERM (``timeout``, a cancelled CI job, ``docker stop``) raised in the main thread, so
    that temporary files go on the way out, as on Ctrl-C: Python's default action ends the
    process at once, and left a partial ``.OUT.*.tmp`` and the read's copy of the input behind."""


# the first signal of a run: its line and exit code, whatever its exception surfaces as (numpy's C
# code can put its own error in its place: a SIGTERM during a read came out as "cannot read as
# gmsh: expected str, ..."); later signals are ignored, so they cannot break off the unwinding
_SIGNALLED: list = []


def _terminate(signum, frame) -> None:
    if not _SIGNALLED:
        _SIGNALLED.extend(["terminated", 128 + signal.SIGTERM])
        _raise(Terminated())


class Interrupted(BaseException):
    """SIGINT (Ctrl-C), raised as ``Terminated`` is: click catches a ``KeyboardInterrupt`` and
    prints an empty line before its own ``Abort``, a second line on stderr."""


def _interrupt(signum, frame) -> None:
    if not _SIGNALLED:
        _SIGNALLED.extend(["interrupted", 130])
        _raise(Interrupted())


def _raise(exception: BaseException) -> None:
    """A signal's exception, through ``meshfile.scratch.interrupt`` once that is loaded (before,
    no temporary file can be in the making); not imported here: its package imports meshio and
    numpy, 0.27 s that ``--version`` and ``--help`` do not need."""
    interrupt = getattr(sys.modules.get("meshsmooth_cli.meshfile.scratch"), "interrupt", None)
    if interrupt is None:
        raise exception
    interrupt(exception)


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the CLI and turns every failure into one line and an exit code. Signals
    raise their exceptions through ``scratch.interrupt``, which holds them back while a
    temporary file is being made."""
    in_main_thread = threading.current_thread() is threading.main_thread()
    with contextlib.suppress(OSError):  # none usable: the commands that need one say so
        tempfile.gettempdir()  # its first call writes a probe file there, which a signal would leave
    handlers = {signal.SIGTERM: _terminate, signal.SIGINT: _interrupt}
    _SIGNALLED.clear()
    previous = {}
    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: _unraisable(hook, unraisable)
    try:
        for number, handler in handlers.items() if in_main_thread else ():
            previous[number] = signal.signal(number, handler)
        return _run(argv)
    except BaseException:  # a signal as the handlers went in (its traceback and exit 1 were seen)
        if not _SIGNALLED:
            raise
        return _signal_code()
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        sys.unraisablehook = hook


def _unraisable(hook, unraisable) -> None:
    """``hook``, Python's report of an exception nothing could catch, but for a signal's: raised in
    a C library's callback (numba's, as it stores a kernel in its cache), it printed 12 lines of
    "Exception ignored on calling ctypes callback function" before the signal's own line."""
    if not isinstance(unraisable.exc_value, (Interrupted, Terminated)):
        hook(unraisable)


def _signal_code() -> int:
    """The line and exit code of the run's first signal."""
    _error(_SIGNALLED[0])
    return _SIGNALLED[1]


def _run(argv: list[str] | None) -> int:
    try:
        threads_setting()  # a bad MESHSMOOTH_THREADS is the caller's error, before any work
    except ValueError as exc:
        _error(str(exc))
        return EXIT_USAGE
    try:
        code = cli.main(args=argv, prog_name="meshsmooth", standalone_mode=False)
        if _SIGNALLED:  # its exception was swallowed on the way (raised in a C callback)
            return _signal_code()
        return int(code or 0)
    except BaseException as exc:
        return _signal_code() if _SIGNALLED else _failure(exc)


def _failure(exc: BaseException) -> int:
    """The one line and exit code of what ended the run (re-raised here to be sorted)."""
    try:
        raise exc
    except Terminated:
        _error("terminated")
        return 128 + signal.SIGTERM
    except click.exceptions.Abort:
        _error("interrupted")
        return 130
    except _NO_ARGS as exc:  # a bare ``meshsmooth``: the help as it reads, not folded into a line
        click.echo(exc.ctx.get_help() if exc.ctx else exc.format_message(), err=True)
        return EXIT_USAGE
    except click.ClickException as exc:
        _error(exc.format_message())
        return EXIT_USAGE
    except _user_errors() as exc:
        _error(str(exc))
        return EXIT_USAGE
    except _stdout_gone():  # the reader went away (e.g. `| head`): not an error
        with contextlib.suppress(OSError, ValueError):  # nothing more for stdout at the exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        _error("interrupted")
        return 130
    except MemoryError:  # the machine's limit, not a bug
        _error("out of memory: the mesh needs more than this machine (or its limit) allows")
        return EXIT_USAGE
    except _refusals(exc):  # what the system refused: a name too long, a full stdout for --help
        names = [os.fsdecode(n) for n in (exc.filename, exc.filename2) if n is not None]
        _error(": ".join([*names, exc.strerror]))
        return EXIT_USAGE
    except Exception as exc:  # the last guard: a bug must still not print a traceback
        ran_out = _exhausted(exc)
        if ran_out:
            _error(f"out of memory: {ran_out} (the machine's or its limit's: ulimit -v, a container)")
            return EXIT_USAGE
        if os.environ.get("MESHSMOOTH_DEBUG", "") not in ("", "0"):
            traceback.print_exc()  # and still exit 3: Python's own exit 1 is check's "fails"
        else:
            _error(f"internal error: {type(exc).__name__}: {exc} (MESHSMOOTH_DEBUG=1 shows more)")
        return EXIT_INTERNAL


def _exhausted(exc: BaseException) -> str:
    """What ran out, where ``exc`` (or an exception it came from) is the machine's limit in other
    words than a MemoryError, else "": a thread that cannot start, a library that cannot be mapped
    (numba's LLVM under ``ulimit -v`` was an "internal error", exit 3)."""
    seen: BaseException | None = exc
    while seen is not None:
        text = str(seen)
        if isinstance(seen, RuntimeError) and "can't start new thread" in text:
            return "a thread could not start"
        if isinstance(seen, OSError) and (seen.errno == errno.ENOMEM or "failed to map segment" in text
                                          or "Cannot allocate memory" in text):
            return "a library or block could not be mapped"
        seen = seen.__cause__ or seen.__context__
    return ""


# what str.splitlines breaks at, and tabs: written as escapes
_BREAKS = {ord("\n"): "\\n", ord("\r"): "\\r", ord("\t"): "\\t"} | {
    c: f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}" for c in map(ord, "\v\f\x1c\x1d\x1e\x85\u2028\u2029")}


def one_line(text: str) -> str:
    """``text`` as one line, its line breaks and tabs written as escapes (folding them into
    blanks named another file: "bad\nfile.msh" came out "bad file.msh", "a  b.msh" "a b.msh")."""
    return text.strip().translate(_BREAKS)


def _error(message: str) -> None:
    line = one_line(message)
    with contextlib.suppress(OSError):  # a stderr that cannot be written: the exit code tells
        click.echo(f"meshsmooth: error: {line}", err=True)
