"""What a silo forked by :mod:`dfl.torchrun` runs: ``forked.py MODULE ARGS...`` (torchrun's ``--run-path``).

The module (``dfl.silo`` or ``dfl.sfl``) is already imported in the fork server, so its code runs as
itself, not as a second ``__main__`` copy. A silo starts from the signal handlers a fresh interpreter
has, whatever the process it was forked from had installed, so torchrun's SIGTERM ends it as it would
end an exec'd silo; ``kill -USR1 PID`` prints every thread's stack.
"""

from __future__ import annotations

import faulthandler
import importlib
import signal
import sys


def run(argv: list[str]) -> None:
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # kill -USR1 PID: every thread's stack, to stderr
    module = importlib.import_module(argv[0])
    sys.argv = [module.__file__, *argv[1:]]
    module.entry()


if __name__ == "__main__":
    run(sys.argv[1:])
