"""The multigraph overlay and compressed messages: the graph side's figures, and real gloo
processes equal to the one-process simulation (:class:`dfl.simulate.Exchange`)."""

import math
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import torch

from dfl import delay, mixing, multigraph as mg, overlay, topology
from dfl.comm import Mixer
from dfl.compress import CHUNK, KEYFRAME_EVERY, PublicCopy, WireMessage, wire_nbytes
from dfl.dpasgd import run
from dfl.links import LinkLayer
from dfl.simulate import Exchange

from procs import spawn
from test_dpasgd import make_trainer

REPO = Path(__file__).resolve().parents[1]
SQUARE = Path(__file__).parent / "data" / "square.gml"
INAT = delay.DelayParams(model_bits=44_961_717, compute_ms=25.4)  # the reference's iNaturalist setting
FEMNIST = delay.DelayParams(model_bits=4_843_243, compute_ms=4.6)


# ----------------------------------------------------------------------------------------- graph side


def test_multiplicities_follow_the_delays_and_the_cap():
    g = mg.build(topology.load("gaia"), FEMNIST, t_max=5)
    ring = overlay.ring(topology.load("gaia"), FEMNIST)
    assert set(g.edges) == set(ring.edges)  # the ring's edges, the ring's delays
    d = {e: g.edges[e]["delay"] for e in g.edges}
    d_min = min(d.values())
    for e, n in mg.multiplicities(g).items():
        assert n == min(5, round(d[e] / d_min)) and n >= 1
    assert max(mg.multiplicities(g).values()) == 5  # gaia's slowest ring edges hit the cap here
    assert g.graph["states"] == mg.num_states(g) == math.lcm(*mg.multiplicities(g).values())
    assert mg.isolated(g, 0) == []  # state 0: every edge strong
    assert set(mg.multiplicities(mg.build(topology.load("gaia"), FEMNIST, t_max=1)).values()) == {1}


def test_a_silo_with_only_weak_edges_is_isolated():
    g = nx.DiGraph(design="multigraph")
    g.add_edges_from([(0, 1, {"multiplicity": 1}), (1, 2, {"multiplicity": 2}), (2, 3, {"multiplicity": 2}),
                      (3, 0, {"multiplicity": 1})])
    assert mg.isolated(g, 1) == [2]  # both of silo 2's edges are weak in odd rounds
    assert mg.isolated(g, 2) == []


def test_multigraph_beats_the_ring_by_the_issue_margin_on_gaia():
    gaia = topology.load("gaia")
    ring_ms = overlay.cycle_time(overlay.ring(gaia, INAT)).ms
    assert ring_ms == pytest.approx(118.1, abs=0.05)
    g = mg.build(gaia, INAT)
    assert overlay.dpasgd_round_ms(g) <= ring_ms / 1.6
    assert np.mean(mg.reference_round_ms(g, 200)) < ring_ms


@pytest.mark.parametrize("name", ["gaia", "nws", "geant"])
def test_multigraph_is_below_the_ring_wherever_an_edge_is_slow(name):
    topo = topology.load(name)
    for params in (FEMNIST, INAT):
        g = mg.build(topo, params)
        ring_ms = overlay.cycle_time(overlay.ring(topo, params)).ms
        got = mg.mean_round_ms(g, 400)
        if max(mg.multiplicities(g).values()) > 1:
            assert got < ring_ms
        else:
            assert got == pytest.approx(ring_ms, rel=0.01)


def test_the_clock_of_a_plain_overlay_tends_to_karps_cycle_time():
    for design in ("ring", "mst", "complete"):
        g = overlay.build(design, topology.load("gaia"), FEMNIST)
        assert mg.mean_round_ms(g, 3_000) == pytest.approx(overlay.cycle_time(g).ms, rel=0.01)


def test_the_clock_counts_pipelined_edges_from_their_send():
    # two silos, 1 -> 0 used every round, 0 -> 1 every 2nd round: silo 1 waits for silo 0 only in even rounds
    g = nx.DiGraph(design="multigraph")
    g.add_node(0, compute_ms=1.0)
    g.add_node(1, compute_ms=1.0)
    g.add_edge(0, 1, delay=11.0, multiplicity=2)  # transit 10
    g.add_edge(1, 0, delay=3.0, multiplicity=1)  # transit 2
    v = mg.clock(g, 4)
    # round 0: both strong, sent now: v1 = 0 + 1 + 10 = 11, v0 = max(1, 0 + 1 + 2) = 3
    assert v[0].tolist() == [3.0, 11.0]
    # round 1: 0 -> 1 weak: v1 = 12; v0 = max(4, 11 + 1 + 2) = 14
    assert v[1].tolist() == [14.0, 12.0]
    # round 2: 0 -> 1 delivers what silo 0 sent after round 0 (at 3): v1 = max(13, 3 + 10) = 13; v0 = max(15, 15)
    assert v[2].tolist() == [15.0, 13.0]


def test_overlay_cli_lists_the_multigraph(tmp_path):
    import json

    proc = subprocess.run([sys.executable, "-m", "dfl.overlay", "--topology", "gaia", "--model-bits", "44961717",
                           "--compute-ms", "25.4", "--json", "--rounds", "200"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rows = {r["design"]: r for r in json.loads(proc.stdout)}
    m = rows["multigraph"]
    assert m["t_max"] == 5 and m["states"] >= 2 and len(m["multiplicities"]) == 11 and m["rounds"] == 200
    assert m["cycle_time_ms"] < rows["ring"]["cycle_time_ms"] / 1.6
    proc = subprocess.run([sys.executable, "-m", "dfl.overlay", "--topology", "gaia", "--model", "fadnet",
                           "--input-size", "64", "--compression", "bf16", "--rounds", "100"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "multigraph: t_max 5" in proc.stdout and "| multigraph |" in proc.stdout


def test_the_graph_side_imports_nothing_above_it():
    code = ("import sys, dfl.overlay, dfl.multigraph, dfl.mixing, dfl.delay, dfl.topology; "
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith(('dfl.models', 'dfl.flat', "
            "'dfl.plot', 'dfl.comm', 'matplotlib'))))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


# -------------------------------------------------------------------------------------- compression


@pytest.mark.parametrize("encoding, bound", [("bf16", 2**-8), ("fp16", 2**-11), ("int8", 1 / 127)])
def test_encodings_round_within_their_precision(encoding, bound):
    x = torch.randn(3 * CHUNK + 17) * torch.logspace(-3, 1, 3 * CHUNK + 17)
    wire = WireMessage(x.numel(), encoding)
    wire.encode_(x)
    err = (wire.decoded() - x).abs()
    if encoding == "int8":  # per chunk: half a step of max|x| / 127
        scale = torch.nn.functional.pad(x.abs(), (0, 4 * CHUNK - x.numel())).view(-1, CHUNK).amax(dim=1)
        assert (err <= scale.repeat_interleave(CHUNK)[: x.numel()] * bound / 2 * 1.0001).all()
    else:  # relative to the value, down to fp16's subnormal step (2**-24)
        assert (err <= torch.clamp_min(x.abs() * bound, 2**-24)).all()
    assert wire.nbytes == wire_nbytes(x.numel(), encoding) < wire_nbytes(x.numel())
    assert wire.all_finite()


def test_public_copies_stay_equal_and_follow_the_sender():
    torch.manual_seed(0)
    x = torch.randn(5_000)
    wire = WireMessage(x.numel(), "int8")
    sender, receiver = PublicCopy(x.numel()), PublicCopy(x.numel())
    first_error = None
    for r in range(30):
        x += 0.001 * torch.randn_like(x)
        sender.send_(x, wire, keyframe=r % KEYFRAME_EVERY == 0)
        receiver.receive_(wire, keyframe=r % KEYFRAME_EVERY == 0)
        assert torch.equal(sender.value, receiver.value)
        error = float((receiver.value - x).abs().max())
        first_error = error if first_error is None else first_error
    # error feedback: the copy is within one difference's rounding, far below the keyframe's
    assert error < first_error / 10


def test_fp16_saturates_instead_of_overflowing():
    wire = WireMessage(4, "fp16")
    wire.encode_(torch.tensor([1e6, -1e6, 1.0, 0.0]))
    assert wire.all_finite() and wire.decoded().tolist() == [65504.0, -65504.0, 1.0, 0.0]


def test_a_corrupt_encoded_message_is_refused():
    from dfl.comm import problem_with

    wire = WireMessage(1_000, "bf16")
    wire.encode_(torch.randn(1_000))
    wire.seal(round=3, sender=1, virtual_s=0.5, wall_s=1.0)
    assert problem_with(wire, 1, 3) is None
    wire.buffer[10] ^= 0x40
    assert "fails its crc32 checksum" in problem_with(wire, 1, 3)
    nan = WireMessage(1_000, "int8")
    nan.encode_(torch.randn(1_000))
    nan.scales[1] = float("nan")
    nan.seal(round=3, sender=1, virtual_s=0.5, wall_s=1.0)
    assert problem_with(nan, 1, 3) == "holds non-finite values"


# ------------------------------------------------------------------------- processes = one process

ROUNDS = 14
#: multiplicities of the square's ring edges, by hand (the square's own delays give 1 everywhere)
FORCED = (1, 2, 3, 1)


def square_multigraph():
    topo = topology.load(SQUARE)
    g = mg.build(topo, delay.DelayParams(model_bits=1e6, compute_ms=1.0))
    order = mg._ring_order(g)
    for (u, v), n in zip(zip(order, order[1:] + order[:1]), FORCED):
        g.edges[u, v]["multiplicity"] = n
    return g, mixing.consensus_matrix(g)


def plan(design):
    if design == "multigraph":
        return square_multigraph()
    g = overlay.build(design, topology.load(SQUARE), delay.DelayParams(model_bits=1e6, compute_ms=1.0))
    return g, mixing.consensus_matrix(g)


def exchange_worker(rank, world, design, encoding, algorithm, out_dir):
    g, a = plan(design)
    view = mixing.OverlayView.for_rank(g, a, rank)
    trainer, msg = make_trainer(rank, algorithm)
    links = LinkLayer(view, emulate=False, compute_ms=1.0)
    mixer = Mixer(view, msg, links, timeout_s=30, rounds=ROUNDS, compression=encoding)
    sent = []
    run(trainer, mixer, links, local_steps=1, start_round=0, rounds=ROUNDS,
        after_round=lambda res: sent.append(res.bytes_sent))
    torch.save({"params": msg.payload.clone(), "sent": sent}, Path(out_dir) / f"params_{rank}.pt")


def simulate_exchange(design, encoding, algorithm):
    torch.set_num_threads(1)
    g, a = plan(design)
    views = [mixing.OverlayView.for_rank(g, a, r) for r in range(4)]
    silos = [make_trainer(r, algorithm) for r in range(4)]
    exchange = Exchange(views, [msg for _, msg in silos], ROUNDS, encoding)
    for r in range(ROUNDS):
        for trainer, _ in silos:
            trainer.begin_round()
            trainer.step()
        exchange.mix_(r)
        for trainer, _ in silos:
            trainer.end_round()
    return torch.stack([msg.payload for _, msg in silos]).numpy()


@pytest.mark.parametrize("design, encoding, algorithm", [("multigraph", "none", "adam"), ("ring", "bf16", "adam"),
                                                         ("multigraph", "int8", "adam"), ("mst", "fp16", "gt")])
def test_processes_equal_the_one_process_exchange(tmp_path, design, encoding, algorithm):
    spawn(exchange_worker, 4, design, encoding, algorithm, str(tmp_path))
    saved = [torch.load(tmp_path / f"params_{r}.pt") for r in range(4)]
    got = np.stack([s["params"].numpy() for s in saved])
    want = simulate_exchange(design, encoding, algorithm)
    assert np.abs(got - want).max() == 0.0  # same messages, same arithmetic, same order
    # what went on the wire: the encoding's size, on a multigraph only in the edges' strong rounds
    g, _ = plan(design)
    numel = saved[0]["params"].numel()
    size = wire_nbytes(numel, encoding)
    for rank in range(4):
        for r, sent in enumerate(saved[rank]["sent"][1:], start=1):
            # a pipelined edge's message is counted when its send is waited on, the round after it is posted
            want_sent = sum(size for o in g.successors(rank)
                            if (n := g.edges[rank, o].get("multiplicity", 1)) == 1
                            or ((r - 1) % n == 0 and r - 1 + n < ROUNDS))
            assert sent == want_sent, (rank, r)
    # and the silos learned together: closer to each other than the same silos alone
    from test_dpasgd import simulate as alone

    n = make_trainer(0)[1].num_params
    solo = alone("ring", 1, algorithm, mix=False)[:, :n]
    spread = np.linalg.norm(want[:, :n] - want[:, :n].mean(axis=0), axis=1).mean()
    assert spread < 0.7 * np.linalg.norm(solo - solo.mean(axis=0), axis=1).mean()


def test_multigraph_with_every_edge_used_every_round_is_the_ring(tmp_path):
    torch.set_num_threads(1)
    topo = topology.load(SQUARE)
    params = delay.DelayParams(model_bits=1e6, compute_ms=1.0)
    g = mg.build(topo, params, t_max=1)
    ring = overlay.ring(topo, params)
    assert set(g.edges) == set(ring.edges)
    assert np.array_equal(mixing.consensus_matrix(g), mixing.consensus_matrix(ring))


# ------------------------------------------------------------------------------ real federations

OUTPOST = Path(__file__).parent / "data" / "outpost.gml"  # three close silos and a far one: slow ring edges
FED_ROUNDS, TC = 12, 5.0


def outpost_args(root, run_dir, *more):
    from conftest import REPO as repo

    sets = [f"topology.name={OUTPOST}", "topology.overlay=multigraph", "comm.compression=int8",
            f"data.root={root}", "data.input_size=32", "data.synth_frames=48", "data.synth_test_frames=32",
            "model.name=dronet", f"train.rounds={FED_ROUNDS}", "eval.every=6", "checkpoint.every=2",
            "checkpoint.keep=8", "links.mode=emulate", f"links.compute_ms={TC}", "links.core_gbps=100",
            "comm.timeout_s=10", f"output.dir={run_dir}", *more]
    return ["--config", str(repo / "launch" / "demo.yaml"), *[x for kv in sets for x in ("--set", kv)]]


def last_params(run_dir):
    from conftest import checkpointed_params

    return checkpointed_params(run_dir, FED_ROUNDS - 1, 4)


@pytest.fixture(scope="module")
def outpost_run(synth4, tmp_path_factory):
    from conftest import errors, torchrun

    run_dir = tmp_path_factory.mktemp("outpost") / "run"
    proc = torchrun(4, *outpost_args(synth4, run_dir))
    assert proc.returncode == 0, errors(proc)
    return run_dir


@pytest.mark.slow
def test_federation_clock_follows_the_multigraph_prediction(outpost_run):
    from dfl import config
    from dfl.comm import build_overlay
    from dfl.runlog import read_jsonl

    cfg = config.load_config(outpost_run / "config.yaml")
    numel = last_params(outpost_run).shape[1]
    g = build_overlay(cfg, topology.load(OUTPOST), numel)
    assert max(mg.multiplicities(g).values()) > 1  # the far silo's edges are pipelined
    rows = [read_jsonl(outpost_run / "silos" / f"silo_{r:02d}.jsonl") for r in range(4)]
    got = np.array([[x["emulated_s"] for x in silo] for silo in rows]).T * 1e3  # (rounds, silos) in ms
    want = mg.clock(g, FED_ROUNDS, TC)
    assert got == pytest.approx(want, rel=1e-6)  # the recursion itself, round by round
    predicted = mg.mean_round_ms(g, FED_ROUNDS, TC)
    assert got[-1].max() / FED_ROUNDS == pytest.approx(predicted, rel=0.01)
    # int8 on the wire, and each edge only in its strong rounds
    size = wire_nbytes(numel, "int8")
    sent = sum(x["bytes_sent"] for silo in rows for x in silo)
    uses = sum(1 + sum(1 for k in range(n, FED_ROUNDS, n)) for n in mg.multiplicities(g).values())
    assert sent == uses * size
    # the summary reports the multigraph's round time, and the losses stayed finite
    import json

    summary = json.loads((outpost_run / "summary.json").read_text())
    assert summary["cycle_time_ms"] == pytest.approx(overlay.dpasgd_round_ms(g))
    assert all(math.isfinite(x["loss"]) for silo in rows for x in silo)


@pytest.mark.slow
def test_killed_multigraph_run_resumes_to_the_same_parameters(synth4, outpost_run, tmp_path):
    from conftest import errors, torchrun

    run_dir = tmp_path / "run"
    killed = torchrun(4, *outpost_args(synth4, run_dir), env={"DFL_FAULT": "kill:2:6"})
    assert killed.returncode != 0
    resumed = torchrun(4, "--resume", str(run_dir))
    assert resumed.returncode == 0, errors(resumed)
    assert "resuming" in resumed.stderr
    # public copies and the pipelined messages in flight came back from the checkpoints
    assert np.array_equal(last_params(run_dir), last_params(outpost_run))
