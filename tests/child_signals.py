"""Starting a child as a terminal's foreground job would be, for the Ctrl-C tests."""

from __future__ import annotations

import signal


def default_sigint() -> None:
    """A ``preexec_fn``: the child takes SIGINT by default, even if this process ignores it.

    A job started in the background of a non-interactive shell (``make test &``,
    ``nohup``) inherits SIGINT ignored, and Python then never raises KeyboardInterrupt:
    a Ctrl-C test would time out although the command under test is right.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
