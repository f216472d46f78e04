"""Bad input, second sweep (issue 26): values are checked where they enter.

Each test names its case of the issue's list ("case 1" .. "case 15", "unclear" for the
paragraph on unclear messages). Every bad input is one line ``PROG: error: ...`` naming the file,
key or flag, exit status 2 (``dataset validate``: 1), and nothing is written. Cases that crashed
the process (a segmentation fault) run in a subprocess.
"""

from __future__ import annotations

import os
import signal
import threading

import pytest

from voke.command import EXIT_INTERRUPTED, command_parser, run_command


def _parser_with(handler):
    """A command with one subcommand ``go`` that runs ``handler(args)``."""

    def add_go(sub):
        sub.add_parser("go").set_defaults(handler=handler)

    return command_parser("prog", "test", [add_go])


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_case11_termination_signals_run_the_interrupt_path(capsys, signum):
    finished = []

    def handler(args):
        try:
            os.kill(os.getpid(), signum)
            threading.Event().wait(5)  # the signal interrupts this wait
            return 0
        finally:
            finished.append(True)  # the handler's cleanup (finalising files) runs

    before = signal.getsignal(signum)
    assert run_command(_parser_with(handler), ["go"]) == EXIT_INTERRUPTED
    assert finished == [True]
    assert capsys.readouterr().err.strip() == "prog: interrupted"
    assert signal.getsignal(signum) == before  # handlers are restored afterwards
