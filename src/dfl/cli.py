"""The ``dfl`` command: launch a federation without counting silos by hand, and watch it.

    dfl run launch/gaia.yaml [--set train.rounds=50] [--resume RUN_DIR] [--max-restarts N]
    dfl sfl launch/gaia_sfl.yaml           # server-based FL: N + 1 processes
    dfl status runs/gaia                   # where a run stands (see dfl.status)
    dfl overlay --topology nws

``dfl run`` checks the config (one-line errors, before any process starts),
reads the silo count from its topology and runs, on this machine::

    python -m dfl.torchrun --standalone --nproc-per-node N -m dfl.silo --config CONFIG ...

which is torchrun with the silos forked from a process that already imported
them (:mod:`dfl.torchrun`: seconds to the first round, the imports' memory
shared); ``--exec`` runs plain ``torchrun`` (a fresh interpreter per silo).

The silos' own log lines reach the terminal; everything else torchrun prints
(its agent's warnings, the per-rank failure report, Python tracebacks) goes to
``RUN_DIR/torchrun.log``. When the federation fails, ``dfl`` ends with a short
summary instead: the first process that failed and how, the last round every
silo has a complete checkpoint for, and the command that resumes; the same
goes to ``RUN_DIR/failure.json`` for ``dfl status``.

For several machines call ``torchrun`` directly (see ``python -m dfl.silo --help``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from dfl import allocator, config, topology
from dfl.children import stopping_with
from dfl.errors import DflError, run_cli

REPORT_FILE = "torchrun.log"
# What the silos log (runlog.setup_logging) and their one-line errors; the rest is torchrun's.
_DFL_LINE = re.compile(r"^(\d\d:\d\d:\d\d (\[silo \d+\] )?[A-Z]+ |error: )")
_FAILURE = re.compile(r"^\s*rank\s*:\s*(\d+) \(local_rank.*?\n\s*exitcode\s*:\s*(-?\d+)", re.M)
_EXIT_LINE = re.compile(r"^dfl\.torchrun: rank (\d+) \(pid \d+\) exitcode (-?\d+)$", re.M)


def torchrun_command(cfg_path: Path | None, overrides: list[str], resume: Path | None, num_silos: int,
                     max_restarts: int, module: str = "dfl.silo", overwrite: bool = False,
                     fork: bool = True) -> list[str]:
    launcher = "dfl.torchrun" if fork else "torch.distributed.run"
    cmd = [sys.executable, "-m", launcher, "--standalone", "--nproc-per-node", str(num_silos)]
    if max_restarts:
        cmd += ["--max-restarts", str(max_restarts)]
    cmd += ["-m", module]
    if cfg_path is not None:
        cmd += ["--config", str(cfg_path)]
    if resume is not None:
        cmd += ["--resume", str(resume)]
    if overwrite:
        cmd += ["--overwrite"]
    for item in overrides:
        cmd += ["--set", item]
    return cmd


def _relay(proc: subprocess.Popen, report, show_all: bool) -> None:
    """Copy torchrun's output to the report; pass the silos' own lines (or all, if asked) to the terminal."""
    for line in proc.stdout:
        report.write(line)
        if show_all or _DFL_LINE.match(line):
            sys.stderr.write(line)
            sys.stderr.flush()


def process_name(rank: int, module: str) -> str:
    """The file stem of torchrun rank ``rank``'s logs: ``silo_03``, or ``server`` for SFL's rank 0."""
    if module == "dfl.sfl":
        return "server" if rank == 0 else f"silo_{rank - 1:02d}"
    return f"silo_{rank:02d}"


def torchrun_failures(report_text: str) -> dict[int, int]:
    """Exit code per failed rank from torchrun's last failure report (negative: killed by that signal), with
    the last attempt's codes of every process where dfl.torchrun printed them (its agent reports only the first)."""
    from dfl.torchrun import EXIT_HEADER

    start = report_text.rfind("Failures:")
    codes = {int(rank): int(code) for rank, code in _FAILURE.findall(report_text[start:] if start >= 0 else "")}
    block = report_text.rfind(EXIT_HEADER)
    if block >= 0:
        codes.update({int(rank): int(code) for rank, code in _EXIT_LINE.findall(report_text[block:])
                      if int(code) != 0})
    return codes


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def first_failure(run_dir: Path, report_text: str, module: str, since: float, labels: list[str]) -> dict:
    """Which process failed first, and how, from the processes' exit records, metrics and torchrun's report.

    torchrun's own "root cause" is only the first exit it happened to observe,
    often a neighbour that noticed the failure, so the evidence is weighed here:
    a process's own error or crash comes first; then a process killed by a
    signal torchrun does not use for its teardown (SIGTERM), the earliest to
    stop writing metrics; then the first neighbour to give up; then whatever
    torchrun reported.
    """
    from dfl.runlog import read_exit_records, read_jsonl
    from dfl.status import describe_record, process_label

    records = {k: v for k, v in read_exit_records(run_dir).items() if v.get("time", 0.0) >= since}
    exits = {process_name(rank, module): code for rank, code in torchrun_failures(report_text).items()}

    def rows(name: str) -> list[dict]:
        path = run_dir / ("server.jsonl" if name == "server" else f"silos/{name}.jsonl")
        return read_jsonl(path) if path.exists() else []

    def after(name: str) -> str:
        last = rows(name)
        return f" after round {last[-1]['round']}" if last else " before its first round"

    def result(name: str, text: str) -> dict:
        silo = int(name[len("silo_"):]) if name.startswith("silo_") else None
        return {"process": name, "silo": silo, "exit_code": exits.get(name),
                "text": f"{process_label(name, labels)} {text}"}

    own = {k: v for k, v in records.items() if v.get("kind") in ("error", "crash")}
    if own:
        name = min(own, key=lambda k: own[k]["time"])
        head, _, tail = describe_record(own[name]).partition(": ")
        return result(name, f"{head}{after(name)}: {tail}")
    killed = [k for k, code in exits.items() if code < 0 and -code != signal.SIGTERM and k not in records]
    if killed:
        name = min(killed, key=lambda k: (rows(k) or [{"time": 0.0}])[-1].get("time", 0.0))
        sig = _signal_name(exits[name])
        if any(f"no message from {process_label(name, labels)} " in r.get("message", "") for r in records.values()):
            # it stopped (or hung) first; torchrun killed it when it tore the group down
            return result(name, f"went silent{after(name)}: its neighbours timed out waiting for it, and torchrun "
                                f"then killed it ({sig})")
        return result(name, f"was killed by {sig}{after(name)}")
    if records:
        name = min(records, key=lambda k: records[k]["time"])
        head, _, tail = describe_record(records[name]).partition(": ")
        return result(name, f"{head}{after(name)}: {tail}")
    if exits:
        name, code = next(iter(exits.items()))
        how = f"was killed by {_signal_name(code)}" if code < 0 else f"exited with code {code}"
        return result(name, how + after(name))
    return {"process": None, "silo": None, "exit_code": None,
            "text": "unknown (no process left a record and torchrun reported no failed rank; see its report)"}


def failure_summary(run_dir: Path, cfg: config.Config, *, code: int, module: str, since: float,
                    report: Path, rerun: list[str], interrupted: bool, max_restarts: int) -> list[str]:
    """The lines ``dfl`` ends a failed federation with; also written to ``RUN_DIR/failure.json``."""
    from dfl import checkpoint
    from dfl.status import FAILURE_FILE, silo_labels

    num_silos = topology.load(cfg.topology.name).num_silos
    labels = silo_labels({"topology": {"name": cfg.topology.name}}, num_silos)
    text = report.read_text(errors="replace") if report.exists() else ""
    start = text.rfind("==== dfl ")
    failure = first_failure(run_dir, text[start:] if start >= 0 else text, module, since, labels)
    if interrupted:
        head = "dfl: interrupted; the federation was stopped."
    else:
        used = f", after {max_restarts} restart(s)" if max_restarts else ""
        head = f"dfl: the federation failed (torchrun exit code {code}{used})."
    lines = [head] if interrupted else [head, f"dfl:   first failure: {failure['text']}"]
    resume = None
    if module == "dfl.sfl":
        lines.append("dfl:   SFL keeps no checkpoints; run it again with: " + shlex.join([*rerun, "--overwrite"]))
        complete = None
    else:
        try:
            complete = checkpoint.newest_loadable(run_dir, num_silos)[0]
        except DflError:
            complete = None
        if (run_dir / "config.yaml").exists():
            resume = f"dfl run --resume {shlex.quote(str(run_dir))}"
            lines.append("dfl:   complete checkpoints: " + (f"round {complete} on every silo" if complete is not None
                                                            else "none yet (resume starts again from round 0)"))
            lines.append(f"dfl:   resume with: {resume}")
        else:
            lines.append("dfl:   the run stopped before its set-up finished; fix the cause above and run again: "
                         + shlex.join(rerun))
    lines.append(f"dfl:   torchrun's full report: {report}")
    record = {"first_failure": "interrupted" if interrupted else failure["text"], "process": failure["process"], "silo": failure["silo"],
              "exit_code": code, "complete_checkpoint": complete, "resume": resume, "report": str(report),
              "time": time.time()}
    try:
        tmp = run_dir / f".{FAILURE_FILE}.tmp"
        tmp.write_text(json.dumps(record, indent=2))
        os.replace(tmp, run_dir / FAILURE_FILE)
    except OSError:
        pass
    return lines


def run(args: argparse.Namespace, module: str = "dfl.silo", extra_ranks: int = 0) -> int:
    from dfl.status import FAILURE_FILE

    if args.resume is not None:
        cfg = config.load_config(args.resume / "config.yaml", args.overrides)
        cfg_path = None
    else:
        cfg = config.load_config(args.config, args.overrides)
        cfg_path = args.config
    from dfl import rundir
    from dfl.silodata import preflight

    num_silos = topology.load(cfg.topology.name).num_silos
    if module == "dfl.sfl":
        from dfl.sfl import refuse_dfl_only

        refuse_dfl_only(cfg)
    preflight(cfg, num_silos)
    run_dir = Path(cfg.output.dir)
    if (pid := rundir.holder(run_dir)) is not None:
        raise DflError(f"run directory {run_dir} is in use by another federation (pid {pid}); "
                       "pick another output.dir or stop that run")
    if args.resume is None and not args.overwrite:
        rundir.refuse_reuse(run_dir)
    n = num_silos + extra_ranks
    cmd = torchrun_command(cfg_path, args.overrides, args.resume, n, args.max_restarts, module, args.overwrite,
                           fork=not args.exec)
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    env.update(allocator.tuned(env))  # as dfl.torchrun sets it, so --exec's fresh silos get it too
    # one machine: keep gloo on loopback unless the user picked an interface
    env.setdefault("GLOO_SOCKET_IFNAME", "lo")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / FAILURE_FILE).unlink(missing_ok=True)
    report_path = run_dir / REPORT_FILE
    print(f"dfl: starting {n} processes: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    print(f"dfl: torchrun's own output goes to {report_path}", file=sys.stderr, flush=True)
    since = time.time()
    interrupted = False
    with report_path.open("a", buffering=1, errors="replace") as report:
        report.write(f"==== dfl {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd)}\n")
        with stopping_with() as stop:  # a SIGTERM to dfl stops torchrun and its silos too
            proc = stop.attach(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                text=True, errors="replace"))
            try:
                _relay(proc, report, args.show_torchrun)
            except KeyboardInterrupt:
                # Ctrl-C reached torchrun too, and it is stopping the silos: keep its last words, then say what to
                # do. Should it not stop (the signal was sent to dfl alone), it is told to after a grace period.
                interrupted = True
                threading.Timer(15.0, lambda: proc.poll() is None and proc.terminate()).start()
                _relay(proc, report, args.show_torchrun)
            code = proc.wait()
        # a SIGTERM as torchrun was finishing anyway: the run is complete, and that is what counts
        interrupted = interrupted or (stop.signal is not None and code != 0)
    if code == 0 and not interrupted:
        return 0
    rerun = ["dfl", "sfl" if module == "dfl.sfl" else "run", *([str(cfg_path)] if cfg_path else []),
             *(["--resume", str(args.resume)] if args.resume else []), *[x for kv in args.overrides for x in ("--set", kv)]]
    for line in failure_summary(run_dir, cfg, code=code, module=module, since=since, report=report_path, rerun=rerun,
                                interrupted=interrupted, max_restarts=args.max_restarts):
        print(line, file=sys.stderr)
    return (stop.exit_code if stop.signal else 130) if interrupted else (code or 1)


def build_parser() -> argparse.ArgumentParser:
    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(prog="dfl", description="Peer-to-peer federated training of driving policies.",
                                     formatter_class=raw,
                                     epilog="examples:\n  dfl run launch/demo.yaml\n  dfl status runs/demo\n"
                                            "  dfl sfl launch/gaia_sfl.yaml\n  dfl overlay --topology nws")
    sub = parser.add_subparsers(dest="cmd", required=True, metavar="{run,sfl,status,overlay}",
                                help="what to do; dfl COMMAND --help for its options")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override one config key (dotted, e.g. train.rounds=50); repeatable")
        p.add_argument("--show-torchrun", action="store_true",
                       help="also show torchrun's own output on the terminal (it always goes to RUN_DIR/torchrun.log)")
        p.add_argument("--overwrite", action="store_true",
                       help="start afresh even if output.dir holds another run, removing that run's state "
                            "(without it such a directory is refused)")
        p.add_argument("--exec", action="store_true",
                       help="start every silo as a fresh interpreter (plain torchrun) instead of forking them from "
                            "a launcher that has imported torch and dfl once (dfl.torchrun)")

    p = sub.add_parser("run", help="train a DFL federation on this machine", formatter_class=raw,
                       description="Train a peer-to-peer (DPASGD) federation: one torchrun process per silo of "
                                   "the config's topology.",
                       epilog="examples:\n  dfl run launch/demo.yaml\n"
                              "  dfl run launch/gaia.yaml --set train.rounds=50 --set output.dir=runs/g50\n"
                              "  dfl run --resume runs/g50          # continue after a failure\n"
                              "  dfl run launch/gaia.yaml --max-restarts 2")
    p.add_argument("config", type=Path, nargs="?",
                   help="YAML run config (see launch/); not needed with --resume, which reads RUN_DIR/config.yaml")
    common(p)
    p.add_argument("--resume", type=Path, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from the last round every silo checkpointed")
    p.add_argument("--max-restarts", type=int, default=0, metavar="N",
                   help="restart the whole group up to N times after a failure; each restart resumes from the "
                        "checkpoints (default %(default)s)")
    q = sub.add_parser("sfl", help="train server-based FL (a server plus one client per silo)",
                       description="Train server-based FL: one server process plus one client per silo.",
                       epilog="example: dfl sfl launch/gaia_sfl.yaml --set train.rounds=50")
    q.add_argument("config", type=Path, help="YAML run config (see launch/gaia_sfl.yaml)")
    common(q)
    q.set_defaults(resume=None, max_restarts=0)
    # these two hand their arguments (and --help) to their own modules
    sub.add_parser("status", help="show where a run stands (per silo, checkpoints, time left)", add_help=False)
    sub.add_parser("overlay", help="compare overlay designs (python -m dfl.overlay)", add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if args.cmd == "overlay":
        from dfl import overlay_cli

        return overlay_cli.main(rest)
    if args.cmd == "status":
        from dfl import status

        return status.main(rest)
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
