"""The command base that both command-line tools (``voke``, ``voke-align``) are built on.

A command is a parser whose subcommands each set a ``handler``: a function ``(args) -> int``
that parses nothing itself, calls library code, prints, and returns an exit status. This module
holds what every command shares:

- the exit statuses :data:`EXIT_OK` (0), :data:`EXIT_PROBLEMS` (1: a check that ran and found
  problems) and :data:`EXIT_BAD_INPUT` (2: an unreadable or invalid file, a bad argument);
- :class:`CommandError` and :data:`BAD_INPUT_ERRORS`, the errors that count as bad input, and
  :func:`error_line`, their one-line message (the web app shows the same line in the browser);
- :func:`command_parser`, which builds a parser from a list of functions that each add one
  subcommand, and :func:`run_command`, which parses, runs the handler and maps bad input to one
  ``PROG: error: ...`` line and exit status 2;
- the argparse argument types: :func:`positive_int`, :func:`positive_float`,
  :func:`non_negative_int`, :func:`non_negative_float`, :func:`finite_float`,
  :func:`number_in` (a range), :data:`seed_int`, :func:`comma_separated_floats`,
  :func:`rgb_color`, :func:`port_number`: every number a flag takes is finite, checked once by
  its type before any library code runs;
- the arguments both commands share, defined once: :func:`add_robot_argument`,
  :func:`add_rig_argument`, :func:`add_board_argument` (:func:`add_config_argument`), and
  :func:`print_warning`.

Adding a subcommand: in the module of its group (``voke/cli/``, ``voke_align/cli/``) write
``add_NAME(sub)`` that calls ``sub.add_parser(...)``, adds its arguments (with the types and
helpers here) and ``set_defaults(handler=_cmd_NAME)``, then list ``add_NAME`` in the command's
``SUBCOMMANDS`` (its package's ``__init__``). Rules about inputs (defaults, what a file must hold) belong in
the library module they concern, not in the handler.

Both ``voke.cli`` and ``voke_align.cli`` (and the web app, for :func:`error_line`) import
these from here; neither command imports the other.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import NoReturn

#: Exit statuses of every command: success, a check that ran and found problems, bad input.
EXIT_OK, EXIT_PROBLEMS, EXIT_BAD_INPUT = 0, 1, 2

#: Exit status after Ctrl-C (128 + SIGINT), as a shell reports it.
EXIT_INTERRUPTED = 130


class CommandError(Exception):
    """Bad input to a command: printed as ``PROG: error: ...`` with exit status 2."""


#: What bad input raises: a command reports these as one line with exit status 2, and the web
#: app shows them in the browser. ``ValueError`` covers ConfigError, DatasetError, PoseError and
#: CheckpointError; ``OSError`` a file that cannot be read or written (missing, permission
#: denied, a read-only folder), an address that does not resolve, a port that is taken.
BAD_INPUT_ERRORS = (CommandError, ValueError, OSError)


def error_line(err: BaseException) -> str:
    """The one-line message of a bad-input error.

    An ``OSError`` about a file reads ``PATH: REASON`` (``out/r.yaml: Permission denied``)
    instead of ``[Errno 13] Permission denied: 'out/r.yaml'``; any message's line breaks (YAML
    parser messages have them) become spaces.

    Args:
        err: The error, usually one of :data:`BAD_INPUT_ERRORS`.

    Returns:
        The message on one line, without the ``PROG: error:`` prefix.
    """
    if isinstance(err, OSError) and err.strerror:
        paths = [str(p) for p in (err.filename, err.filename2) if p is not None]
        text = f"{' -> '.join(paths)}: {err.strerror}" if paths else err.strerror
    else:
        text = str(err) or type(err).__name__
    return " ".join(text.split())


class OneLineErrorParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose bad-argument message is one line, as every other error is.

    argparse prints its usage block above the message; this parser prints only
    ``PROG SUB: error: MESSAGE (PROG SUB --help shows the usage)`` and exits with status 2. Its
    subcommands' parsers are of the same class (argparse makes them with the parent's).
    """

    def error(self, message: str) -> NoReturn:
        """Print the one-line message and exit with status 2."""
        self.exit(
            EXIT_BAD_INPUT, f"{self.prog}: error: {message} ({self.prog} --help shows the usage)\n"
        )


def command_parser(
    prog: str,
    description: str,
    subcommands: Sequence[Callable[[argparse._SubParsersAction], None]],
) -> argparse.ArgumentParser:
    """The parser of a command with subcommands (``voke``, ``voke-align``).

    Args:
        prog: The command's name, the prefix of its error lines.
        description: What ``PROG --help`` says first.
        subcommands: Functions that each add one subparser whose defaults hold its
            ``handler``, in the order ``PROG --help`` lists them.

    Returns:
        The parser; a subcommand is required.
    """
    parser = OneLineErrorParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in subcommands:
        add(sub)
    return parser


def run_command(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run the chosen handler.

    Bad input (:data:`BAD_INPUT_ERRORS`) becomes one ``PROG: error: ...`` line
    (:func:`error_line`) on stderr and exit status 2; Ctrl-C, SIGTERM and SIGHUP
    (:func:`interrupt_on_termination`) exit status 130. A bad argument exits with status 2 from
    argparse itself.

    Args:
        parser: A parser from :func:`command_parser`.
        argv: The arguments after the command name; ``None``: ``sys.argv[1:]``.

    Returns:
        The exit status.
    """
    args = parser.parse_args(argv)
    try:
        with interrupt_on_termination():
            return args.handler(args)
    except BAD_INPUT_ERRORS as err:
        print(f"{parser.prog}: error: {error_line(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


#: The signals a command treats like Ctrl-C: what systemd, ``docker stop`` and ROS 2 launch send
#: (SIGTERM) and a closed terminal (SIGHUP, where the platform has it).
TERMINATION_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)
)


def _raise_interrupt(signum: int, frame: object) -> None:
    """A signal handler: raise ``KeyboardInterrupt`` in the main thread, as Ctrl-C does."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def interrupt_on_termination() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise ``KeyboardInterrupt`` like SIGINT.

    So every interrupt path (recordings and sinks finalised, files renamed into place, exit
    status 130) also runs when a service manager stops the command. The previous handlers come
    back afterwards. Outside the main thread (where Python cannot set handlers) nothing changes.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _raise_interrupt) for sig in TERMINATION_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


# --------------------------------------------------------------------------------------------
# argparse argument types: each takes the argument's text and returns its value, or raises
# ArgumentTypeError, which argparse prints as "PROG: error: argument --X: MESSAGE" (exit 2).
# --------------------------------------------------------------------------------------------


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text}")
    return value


def non_negative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def comma_separated_floats(text: str) -> list[float]:
    """An argparse type: comma-separated numbers (``0,1.5,3``) -> a list; empty items skipped."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = [math.nan]
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected comma-separated finite numbers, got {text!r}")
    return values


def rgb_color(text: str) -> tuple[float, float, float]:
    """An argparse type: ``R,G,B`` with each channel in 0..1 -> a tuple."""
    try:
        rgb = tuple(float(c) for c in text.split(","))
    except ValueError:
        rgb = ()
    if len(rgb) != 3 or not all(0 <= c <= 1 for c in rgb):
        raise argparse.ArgumentTypeError(f"expected R,G,B with each channel in 0..1, got {text!r}")
    return rgb


def finite_float(text: str) -> float:
    """An argparse type: a finite number (``nan`` and ``inf`` are refused)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def number_in(low: float, high: float, *, integer: bool = False) -> Callable[[str], float]:
    """An argparse type for a finite number (or, with ``integer``, an integer) in low..high.

    ``type=number_in(1, 64)`` refuses ``--decimate 300`` in argparse, before any library (or
    native code) sees it.

    Args:
        low: The smallest value allowed.
        high: The largest value allowed.
        integer: Only integers (``int`` values).

    Returns:
        The type function.
    """
    kind = "an integer" if integer else "a number"

    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            value = math.nan
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"expected {kind} in {low}..{high}, got {text!r}")
        return value

    parse.__name__ = f"{'integer' if integer else 'number'} in {low}..{high}"
    return parse


#: An argparse type: a random seed, an integer 0 .. 2**32 - 1 (what every library takes).
seed_int = number_in(0, 2**32 - 1, integer=True)


def port_number(text: str) -> int:
    """An argparse type: a TCP/UDP port, 0 (any free port) to 65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535, got {value}")
    return value


# --------------------------------------------------------------------------------------------
# Arguments both commands share: the configs a subcommand loads, defined once.
# --------------------------------------------------------------------------------------------


def add_config_argument(
    p: argparse.ArgumentParser,
    kind: str,
    *,
    required: bool = False,
    default: str | None = None,
    use: str | None = None,
    note: str | None = None,
) -> None:
    """Add ``--KIND``: a config of that kind, a YAML file or a built-in name (``voke configs``).

    The help reads ``KIND config[ USE], a YAML file or a built-in name (NOTE; default: DEFAULT)``.

    Args:
        p: The parser to add the argument to.
        kind: The flag's name and the config it names: ``robot``, ``rig``, ``board``.
        required: The flag must be given.
        default: The built-in name used when the flag is left out.
        use: What the subcommand does with the config, after ``KIND config`` (``to render``).
        note: What else the help says in brackets, such as what is used when the flag is left
            out and there is no default (``default: the dataset's rig``).
    """
    default_text = None if default is None else "default: %(default)s"
    brackets = [text for text in (note, default_text) if text]
    text = f"{kind} config{f' {use}' if use else ''}, a YAML file or a built-in name"
    if brackets:
        text += f" ({'; '.join(brackets)})"
    p.add_argument(f"--{kind}", required=required, default=default, help=text)


def add_robot_argument(p: argparse.ArgumentParser, **options) -> None:
    """Add ``--robot``, a robot config; ``options`` as for :func:`add_config_argument`."""
    add_config_argument(p, "robot", **options)


def add_rig_argument(p: argparse.ArgumentParser, **options) -> None:
    """Add ``--rig``, a rig config; ``options`` as for :func:`add_config_argument`."""
    add_config_argument(p, "rig", **options)


def add_board_argument(p: argparse.ArgumentParser, **options) -> None:
    """Add ``--board``, a tag board config; ``options`` as for :func:`add_config_argument`."""
    add_config_argument(p, "board", **options)


def print_warning(prog: str, text: str) -> None:
    """Print ``PROG: warning: TEXT`` on stderr: something the user should know, not an error."""
    print(f"{prog}: warning: {text}", file=sys.stderr)
