"""The audits a reviewer switches on with DFL_AUDIT: files a process touched, bytes it moved, and their summary."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
from importlib.machinery import ModuleSpec
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist

from dfl import audit, mixing
from dfl.comm import Mixer
from dfl.evaluate import federated_average
from dfl.flat import FlatMessage
from dfl.links import LinkLayer

from conftest import REPO
from procs import spawn

# ---------------------------------------------------------------------------------------------------- file audit

# Runs in a fresh interpreter: the audit hook cannot be removed, so it stays out of the test process.
FILE_SCRIPT = r"""
import os, sys
from pathlib import Path
import numpy as np
from dfl import audit

root = Path(sys.argv[1])
fd = os.open(root / "by_fd.txt", os.O_RDONLY)  # before the audit: seen only when Python opens the descriptor
os.chdir(root)
audit.install_file_audit(root / "record.txt")
with open("opened.txt") as f:  # relative
    f.read()
(root / "link.bin").read_bytes()  # a symbolic link to target.bin
for _ in range(3):
    np.load(root / "frames.npy")
os.fdopen(fd).read()
os.listdir(root / "listed")
with os.scandir(root / "scanned") as it:
    list(it)
"""


def run_python(script: str, *args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=60,
                          cwd=REPO, **kwargs)


@pytest.fixture
def touched(tmp_path):
    """What FILE_SCRIPT recorded, and the folder it worked in."""
    root = Path(os.path.realpath(tmp_path))
    for name in ("opened.txt", "by_fd.txt", "target.bin", "untouched.txt"):
        (root / name).write_text(name)
    (root / "link.bin").symlink_to(root / "target.bin")
    np.save(root / "frames.npy", np.zeros((2, 1, 4, 4), dtype=np.uint8))
    for folder in ("listed", "scanned", "secret"):
        (root / folder).mkdir()
        (root / folder / "frame.png").write_bytes(b"\x89PNG")
    proc = run_python(FILE_SCRIPT, str(root))
    assert proc.returncode == 0, proc.stderr
    return root, (root / "record.txt").read_text().splitlines()


def test_file_audit_records_each_path_it_touched_resolved_and_once(touched):
    root, lines = touched
    seen = set(lines)
    for name in ("opened.txt", "target.bin", "frames.npy", "by_fd.txt", "listed", "scanned"):
        assert str(root / name) in seen, name
    assert len(lines) == len(seen)  # frames.npy was loaded three times
    assert all(line.startswith("/") for line in lines)


def test_file_audit_leaves_out_what_was_never_touched(touched):
    root, lines = touched
    seen = set(lines)
    never = ["untouched.txt", "link.bin", "secret", "secret/frame.png", "listed/frame.png", "scanned/frame.png",
             "record.txt"]  # a listed folder's files are not opened; a link is recorded as its target
    assert not [name for name in never if str(root / name) in seen]


def test_file_record_survives_sigkill(tmp_path):
    script = ("import sys, time\nfrom dfl import audit\naudit.install_file_audit(sys.argv[1])\n"
              "open(sys.argv[2]).close()\nprint('opened', flush=True)\ntime.sleep(60)\n")
    frame = tmp_path / "frame.png"
    frame.write_bytes(b"\x89PNG")
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "files.txt"), str(frame)], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "opened"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        proc.kill()
        proc.stdout.close()
    assert os.path.realpath(frame) in audit.read_files(tmp_path / "files.txt")


def test_read_files_leaves_out_a_torn_last_line(tmp_path):
    record = tmp_path / "x.files.txt"
    record.write_text("/data/a.png\n/data/b.png\n/data/c.p")
    assert audit.read_files(record) == {"/data/a.png", "/data/b.png"}


# ---------------------------------------------------------------------------------------------------- comm audit

PAYLOAD_BYTES = 10 * 8  # torch.arange(10, dtype=float64)
REDUCE_BYTES = 5 * 4  # int32
BATCH_BYTES = 3 * 4  # float32
MIX_PARAMS = 6
ROOT_SAYS = {"round": 3}


def comm_worker(rank, world, folder):
    """Each kind of call once, from this function and through dfl code."""
    os.environ[audit.ENV_VAR] = folder
    audit.install_from_env(f"silo_{rank:02d}")
    (Path(folder) / f"frame_{rank}.png").read_bytes()  # each silo reads its own frame
    peer = 1 - rank
    if rank == 0:
        dist.isend(torch.arange(10, dtype=torch.float64), dst=peer).wait()
    else:
        got = torch.zeros(10, dtype=torch.float64)
        dist.irecv(got, src=peer).wait()
        assert torch.equal(got, torch.arange(10, dtype=torch.float64))
    dist.all_reduce(torch.ones(5, dtype=torch.int32))
    dist.barrier()

    view = mixing.OverlayView(rank, ("a", "b"), 0.5, {peer: 0.5}, (peer,), {peer: 0.0})
    msg = FlatMessage(MIX_PARAMS)
    msg.payload.fill_(float(rank))
    Mixer(view, msg, LinkLayer(view, emulate=False), timeout_s=30).mix_(0, last=True)
    assert torch.allclose(msg.payload, torch.full((MIX_PARAMS,), 0.5))
    federated_average(torch.ones(MIX_PARAMS), [], 1.0, None)

    inbox = torch.zeros(3)
    ops = [dist.P2POp(dist.isend, torch.full((3,), float(rank)), peer), dist.P2POp(dist.irecv, inbox, peer)]
    for work in dist.batch_isend_irecv(ops):
        work.wait()
    assert torch.equal(inbox, torch.full((3,), float(peer)))
    out = [None, None]
    dist.all_gather_object(out, {"rank": rank})
    assert out == [{"rank": 0}, {"rank": 1}]
    said = [ROOT_SAYS] if rank == 0 else [None]
    dist.broadcast_object_list(said, src=0)
    assert said == [ROOT_SAYS]
    part = torch.zeros(2)
    dist.scatter(part, [torch.zeros(2), torch.ones(2)] if rank == 0 else None, src=0)
    assert torch.equal(part, torch.full((2,), float(rank)))
    dist.barrier()


@pytest.fixture(scope="module")
def comm_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("audit")
    for rank in range(2):
        (folder / f"frame_{rank}.png").write_bytes(b"\x89PNG")
    spawn(comm_worker, 2, str(folder))
    return folder


def expected_calls(rank: int) -> list[tuple]:
    """(op, bytes, peer, caller) of every call comm_worker makes on ``rank``, in order."""
    here, peer, mix = f"{comm_worker.__module__}:comm_worker", 1 - rank, FlatMessage(MIX_PARAMS).nbytes
    return [("isend" if rank == 0 else "irecv", PAYLOAD_BYTES, peer, here),
            ("all_reduce", REDUCE_BYTES, None, here),
            ("barrier", 0, None, here),
            ("irecv", mix, peer, "dfl.comm:Mixer._post"),
            ("isend", mix, peer, "dfl.comm:Mixer._send_now"),
            ("all_reduce", (MIX_PARAMS + 1) * 4, None, "dfl.evaluate:federated_average"),
            ("all_reduce", 2 * 8, None, "dfl.evaluate:federated_average"),
            ("isend", BATCH_BYTES, peer, here),
            ("irecv", BATCH_BYTES, peer, here),
            ("all_gather_object", len(pickle.dumps({"rank": rank})), None, here),
            # the root sends objects of a known size, the others receive them (unsized until they arrive)
            ("broadcast_object_list", len(pickle.dumps(ROOT_SAYS)) if rank == 0 else None, 0, here),
            ("scatter", 2 * 4 * (2 if rank == 0 else 1), 0, here),  # the root's scatter list, elsewhere the output
            ("barrier", 0, None, here)]


@pytest.mark.parametrize("rank", [0, 1])
def test_comm_audit_records_every_call_with_exact_bytes_peer_and_caller(comm_folder, rank):
    rows = audit.read_comm(comm_folder / f"silo_{rank:02d}.comm.jsonl")
    assert [(r["op"], r["bytes"], r["peer"], r["caller"]) for r in rows] == expected_calls(rank)
    assert {(r["rank"], r["group_size"]) for r in rows} == {(rank, 2)}
    assert rows[0]["dtypes"] == ["float64"] and rows[0]["shapes"] == [[10]]
    assert [r.get("batch", False) for r in rows[7:9]] == [True, True]
    assert rows[9]["objects"] == 1


def test_summarise_totals_the_records_of_each_process(comm_folder):
    mix = FlatMessage(MIX_PARAMS).nbytes
    got = audit.summarise(comm_folder)
    assert set(got) == {"silo_00", "silo_01"}
    s0, s1 = got["silo_00"], got["silo_01"]
    assert (s0.sent_bytes, s0.received_bytes) == (PAYLOAD_BYTES + mix + BATCH_BYTES, mix + BATCH_BYTES)
    assert (s1.sent_bytes, s1.received_bytes) == (mix + BATCH_BYTES, PAYLOAD_BYTES + mix + BATCH_BYTES)
    assert s0.sent_to == {1: PAYLOAD_BYTES + mix + BATCH_BYTES} and s1.received_from == {0: s0.sent_to[1]}
    assert s0.calls[("all_reduce", "dfl.evaluate:federated_average")] == audit.OpTotal(2, (MIX_PARAMS + 1) * 4 + 16)
    assert s0.calls[("barrier", f"{comm_worker.__module__}:comm_worker")] == audit.OpTotal(2, 0)
    assert (s0.unsized, s1.unsized) == (0, 1)  # rank 1 received the broadcast objects
    assert s0.files == s1.files == 1  # install_from_env kept a file record too


def test_cli_prints_the_summary(comm_folder):
    proc = subprocess.run([sys.executable, "-m", "dfl.audit", str(comm_folder)], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "silo_01" in proc.stdout and "dfl.comm:Mixer._send_now" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "dfl.audit", str(comm_folder), "--json", "--under", str(comm_folder)],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["processes"]["silo_00"]["sent_bytes"] == PAYLOAD_BYTES + FlatMessage(MIX_PARAMS).nbytes + BATCH_BYTES
    assert out["under"] == {f"silo_0{r}": [str(comm_folder.resolve() / f"frame_{r}.png")] for r in range(2)}


def test_cli_help_and_a_missing_folder(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dfl.audit", "--help"], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0 and "example" in proc.stdout
    for text in ("DIR", "--under PATH", "--json"):
        assert text in proc.stdout, text
    proc = subprocess.run([sys.executable, "-m", "dfl.audit", str(tmp_path / "nothing")], capture_output=True,
                          text=True, cwd=REPO)
    assert proc.returncode == 2 and "no such folder" in proc.stderr


@pytest.fixture
def comm_audit(tmp_path):
    """The comm audit installed in this process (no process group), undone afterwards."""
    path = tmp_path / "me.comm.jsonl"
    audit.install_comm_audit(path)
    yield path
    audit.uninstall()


def test_install_is_idempotent_and_uninstall_restores_torch(comm_audit):
    isend, p2p = audit._originals["isend"], audit._originals["P2POp"]
    assert dist.isend is not isend and dist.isend.__wrapped__ is isend
    audit.install_comm_audit(comm_audit)
    assert dist.isend.__wrapped__ is isend and dist.P2POp.__bases__ == (p2p,)  # nothing wrapped twice
    audit.uninstall()
    assert dist.isend is isend and dist.P2POp is p2p and not getattr(dist.barrier, "_dfl_audit", False)


def call_from(module: str, spec: str | None, code: str, **names):
    """Define ``f`` in a fake module (``__name__`` and ``__spec__`` as given) and call it."""
    scope = {"__name__": module, "__spec__": None if spec is None else ModuleSpec(spec, None), "dist": dist, **names}
    exec(compile(code, f"<{module}>", "exec"), scope)
    with pytest.raises((RuntimeError, ValueError)):  # no process group here: the record is written before the call
        scope["f"]()


def test_caller_is_the_nearest_dfl_function_else_the_direct_caller(comm_audit):
    helper = {"__name__": "somelib", "dist": dist}
    exec("def helper():\n    dist.barrier()\n", helper)
    call_from("dfl.fake", None, "def f():\n    helper()\n", helper=helper["helper"])  # dfl code, through a helper
    call_from("__main__", "dfl.silo_like", "def f():\n    dist.barrier()\n")  # python -m dfl.silo_like
    call_from("outside", None, "def f():\n    helper()\n", helper=helper["helper"])  # no dfl code on the stack
    rows = audit.read_comm(comm_audit)
    assert [r["caller"] for r in rows] == ["dfl.fake:f", "dfl.silo_like:f", "somelib:helper"]
    assert [(r["op"], r["bytes"], r["group_size"]) for r in rows] == [("barrier", 0, None)] * 3


def test_install_from_env_does_nothing_without_the_variable(monkeypatch, tmp_path):
    monkeypatch.delenv(audit.ENV_VAR, raising=False)
    barrier = dist.barrier
    audit.install_from_env("silo_00")
    assert dist.barrier is barrier and audit._comm is None and audit._files is None
    monkeypatch.setenv(audit.ENV_VAR, str(tmp_path))
    with pytest.raises(ValueError, match="plain file name"):
        audit.install_from_env("../silo_00")
    assert dist.barrier is barrier and not list(tmp_path.iterdir())


def test_summarise_records_by_direction_op_and_caller(tmp_path):
    rows = [{"op": "isend", "bytes": 100, "peer": 1, "caller": "dfl.comm:Mixer.mix_"},
            {"op": "isend", "bytes": 100, "peer": 2, "caller": "dfl.comm:Mixer.mix_"},
            {"op": "send", "bytes": 10, "peer": 1, "caller": "x:f"},
            {"op": "send_object_list", "bytes": 5, "peer": 3, "caller": "x:f"},
            {"op": "irecv", "bytes": 100, "peer": None, "caller": "dfl.comm:Mixer._post"},
            {"op": "recv_object_list", "bytes": None, "peer": 1, "caller": "x:f"},
            {"op": "all_reduce", "bytes": 56, "peer": None, "caller": "dfl.evaluate:federated_average"},
            {"op": "broadcast", "bytes": 8, "peer": 0, "caller": "dfl.silo:Silo._resume"}]
    (tmp_path / "server.comm.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"op": "is')
    (tmp_path / "silo_00.files.txt").write_text("/data/a.png\n/data/b.png\n")
    got = audit.summarise(tmp_path)
    s = got["server"]
    assert (s.sent_bytes, s.received_bytes, s.unsized, s.files) == (215, 100, 1, None)
    assert s.sent_to == {1: 110, 2: 100, 3: 5} and s.received_from == {-1: 100, 1: 0}
    assert s.calls[("isend", "dfl.comm:Mixer.mix_")] == audit.OpTotal(2, 200)
    assert s.calls[("broadcast", "dfl.silo:Silo._resume")] == audit.OpTotal(1, 8)  # a collective: not p2p
    assert got["silo_00"].files == 2 and not got["silo_00"].calls
    assert "dfl.evaluate:federated_average" in audit.format_summary(got)
