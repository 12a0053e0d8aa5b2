"""The ``dfl`` command: launch a federation without counting silos by hand.

    dfl run launch/gaia.yaml [--set train.rounds=50] [--resume RUN_DIR] [--max-restarts N]
    dfl sfl launch/gaia_sfl.yaml           # server-based FL: N + 1 processes
    dfl overlay --topology nws

``dfl run`` checks the config (one-line errors, before any process starts),
reads the silo count from its topology and runs, on this machine::

    torchrun --standalone --nproc-per-node N -m dfl.silo --config CONFIG ...

For several machines call ``torchrun`` directly (see ``python -m dfl.silo --help``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from dfl import config, topology
from dfl.errors import DflError, run_cli


def torchrun_command(cfg_path: Path | None, overrides: list[str], resume: Path | None, num_silos: int,
                     max_restarts: int, module: str = "dfl.silo") -> list[str]:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(num_silos)]
    if max_restarts:
        cmd += ["--max-restarts", str(max_restarts)]
    cmd += ["-m", module]
    if cfg_path is not None:
        cmd += ["--config", str(cfg_path)]
    if resume is not None:
        cmd += ["--resume", str(resume)]
    for item in overrides:
        cmd += ["--set", item]
    return cmd


def run(args: argparse.Namespace, module: str = "dfl.silo", extra_ranks: int = 0) -> int:
    if args.resume is not None:
        cfg = config.load_config(args.resume / "config.yaml", args.overrides)
        cfg_path = None
    else:
        cfg = config.load_config(args.config, args.overrides)
        cfg_path = args.config
    n = topology.load(cfg.topology.name).num_silos + extra_ranks
    cmd = torchrun_command(cfg_path, args.overrides, args.resume, n, args.max_restarts, module)
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    # one machine: keep gloo on loopback unless the user picked an interface
    env.setdefault("GLOO_SOCKET_IFNAME", "lo")
    print(f"dfl: starting {n} processes: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    return subprocess.call(cmd, env=env)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dfl", description="Peer-to-peer federated training of driving policies.")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="train a DFL federation on this machine")
    p.add_argument("config", type=Path, nargs="?")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR")
    p.add_argument("--max-restarts", type=int, default=0, help="restart the group this often after a failure")
    q = sub.add_parser("sfl", help="train server-based FL (a server plus one client per silo)")
    q.add_argument("config", type=Path)
    q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    q.set_defaults(resume=None, max_restarts=0)
    sub.add_parser("overlay", help="compare overlay designs (python -m dfl.overlay)", add_help=False)
    args, rest = parser.parse_known_args(argv)
    if args.cmd == "overlay":
        from dfl import overlay

        return overlay.main(rest)
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    if args.cmd == "sfl":
        return run(args, module="dfl.sfl", extra_ranks=1)
    if args.config is None and args.resume is None:
        raise DflError("dfl run needs a CONFIG file or --resume RUN_DIR")
    return run(args)


def entry() -> None:
    """The installed ``dfl`` command: user errors are one line and exit code 2."""
    run_cli(main)


if __name__ == "__main__":
    entry()
