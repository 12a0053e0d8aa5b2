"""torchrun, with the silos forked from a process that has already imported them.

    python -m dfl.torchrun --standalone --nproc-per-node 11 -m dfl.silo --config launch/gaia.yaml

takes torchrun's own arguments and runs torchrun's own agent (rendezvous,
restarts, failure reports), with one difference: the silos are not fresh
interpreters. torchrun starts them with ``--start-method forkserver``: a fork
server, itself a fresh interpreter started before any silo, imports the module
asked for (``dfl.silo`` or ``dfl.sfl``: torch, numpy and every dfl module a silo
uses), freezes those objects for the garbage collector (:mod:`dfl.preload`) and
then forks each silo (``--run-path`` :mod:`dfl.forked`, which calls the module's
``entry()``). A silo begins with everything imported, and the pages of those
imports (torch's registries, Python's module objects) stay shared between the
silos instead of being built once per process: on 2 cores, 11 silos reach their
first round in a few seconds rather than after ~2 s of CPU each, and what a
silo holds alone (USS) drops from ~170 MB to ~30-50 MB (``make bench-scale``).

Each silo is still its own OS process with its own gloo process groups, data
and model; nothing it writes is shared (fork copies a page on its first write).
The fork server, not torchrun's agent, is what forks: the agent hosts the
rendezvous store and runs threads, and a child forked from it inherits that
store's sockets and any lock a thread held (a silo forked that way now and then
hung connecting to the store); the fork server has neither. ``OMP_NUM_THREADS=1``
is set before anything imports torch, so no intra-op thread pool exists to fork,
and glibc's allocator is told to keep freed memory for the next step
(:mod:`dfl.allocator`).

Where this is not offered (not Linux) or ``--start-method``, ``--run-path`` or
``--no-python`` is given, the arguments go to torchrun unchanged. ``dfl run
--exec`` launches plain ``torchrun`` instead, and plain ``torchrun -m dfl.silo``
always works (several machines, other launchers).
"""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import importlib.util
import os
import signal
import sys
from pathlib import Path

from dfl import allocator

#: Modules this launcher forks; anything else goes to torchrun as it is.
FORKABLE = ("dfl.silo", "dfl.sfl")
#: The file a forked silo runs (``--run-path``): it hands over to the named module's ``entry()``.
FORKED_ENTRY = str(Path(__file__).with_name("forked.py"))


def build_parser() -> argparse.ArgumentParser:
    """torchrun's own parser, under this module's name, with an example."""
    from torch.distributed.run import get_args_parser

    parser = get_args_parser()
    parser.prog = "python -m dfl.torchrun"
    parser.description = __doc__.splitlines()[0] + " (the options are torchrun's)."
    parser.epilog = ("example:\n  python -m dfl.torchrun --standalone --nproc-per-node 11 -m dfl.silo "
                     "--config launch/gaia.yaml")
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    for action in parser._actions:
        if action.dest == "training_script_args" and not action.help:
            action.help = "the module's (or script's) own arguments, e.g. --config FILE --set KEY=VALUE"
    return parser


def parse(argv: list[str]) -> tuple[argparse.Namespace, str | None]:
    """torchrun's arguments as its own parser reads them, set to fork when the module run is a
    forkable one and nothing says otherwise, and that module (None: run as given).

    Left as given: not Linux, a script rather than ``-m MODULE``, another module, or an explicit
    ``--start-method``, ``--run-path`` or ``--no-python``. A forked silo runs :data:`FORKED_ENTRY`
    (torchrun's ``--run-path``), which calls the preloaded module's ``entry()``.
    """
    args = build_parser().parse_args(argv)
    own = argv[: len(argv) - len(args.training_script_args)]  # torchrun's options, before the module's arguments
    explicit = any(a.split("=")[0] in ("--start-method", "--start_method") for a in own)
    if (sys.platform != "linux" or not args.module or args.training_script not in FORKABLE or explicit
            or args.run_path or args.no_python):
        return args, None
    module = args.training_script
    args.module, args.run_path, args.start_method = False, True, "forkserver"
    args.training_script = FORKED_ENTRY
    args.training_script_args = [module, *args.training_script_args]
    return args, module


#: The line before every silo's exit code in a failed attempt (dfl.cli reads the last such block).
EXIT_HEADER = "dfl.torchrun: exit codes of this attempt's processes:"


def report_exit_codes() -> None:
    """After a failed attempt, print every process's exit code (``dfl.torchrun: rank R (pid P) exitcode C``).

    torchrun's multiprocessing agent reports only the first process it saw fail, where its exec'd
    one lists them all; ``dfl run``'s failure summary weighs every exit (a silo killed by a signal
    against its neighbours that gave up), so this prints them once all have been joined. Ranks are
    local ranks, which are the ranks on one host (``--standalone``, as ``dfl run`` launches).
    """
    spawn = importlib.import_module("torch.multiprocessing.spawn")  # the module (the package exports a function so named)
    join = spawn.ProcessContext.join

    def join_and_report(self, *args, **kwargs):
        try:
            return join(self, *args, **kwargs)
        finally:
            codes = [p.exitcode for p in self.processes]
            if any(codes) and None not in codes and not getattr(self, "_dfl_reported", False):
                self._dfl_reported = True
                lines = [EXIT_HEADER] + [f"dfl.torchrun: rank {rank} (pid {p.pid}) exitcode {code}"
                                         for rank, (p, code) in enumerate(zip(self.processes, codes))]
                print("\n".join(lines), file=sys.stderr, flush=True)

    spawn.ProcessContext.join = join_and_report


def main(argv: list[str] | None = None) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # before torch is imported: no thread pool to fork
    # read by glibc when each process starts: the fork server (and the silos forked from it) or each exec'd silo
    os.environ.update(allocator.tuned(os.environ))
    args, module = parse(list(sys.argv[1:] if argv is None else argv))
    if module is not None:
        import multiprocessing

        # The fork server: a fresh interpreter that imports the module, then dfl.preload (which freezes what was
        # imported), and forks every silo on the agent's request.
        multiprocessing.set_forkserver_preload([module, "dfl.preload"])
        report_exit_codes()
    # kill -USR1 PID prints every thread's stack, here and in every silo forked from here (they inherit it)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    from torch.distributed.run import run

    run(args)


if __name__ == "__main__":
    main()
