"""TensorBoard event files: written live through the sinks and after the fact from JSONL, then read back.

The reader below parses the TFRecord framing (with its own CRC-32C, not the writer's) and the Event
protobufs, so these tests check the files themselves; where the tensorboard package is installed its
EventAccumulator reads them too.
"""

from __future__ import annotations

import json
import struct
import sys
from collections import defaultdict
from pathlib import Path

import pytest

from dfl import tensorboard as tb
from dfl.errors import DflError, run_cli
from dfl.runlog import JsonlSink


def _crc32c_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


CRC_TABLE = _crc32c_table()


def masked_crc32c(data: bytes) -> int:
    """TFRecord's checksum: CRC-32C (Castagnoli), rotated and offset."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc = CRC_TABLE[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    crc ^= 0xFFFFFFFF
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_records(path: Path) -> list[bytes]:
    """The payloads of a TFRecord file, every length and payload checksum verified."""
    data, records, pos = path.read_bytes(), [], 0
    while pos < len(data):
        header = data[pos:pos + 8]
        (length,), (header_crc,) = struct.unpack("<Q", header), struct.unpack("<I", data[pos + 8:pos + 12])
        assert header_crc == masked_crc32c(header), f"{path}: bad length checksum at byte {pos}"
        payload = data[pos + 12:pos + 12 + length]
        (payload_crc,) = struct.unpack("<I", data[pos + 12 + length:pos + 16 + length])
        assert len(payload) == length and payload_crc == masked_crc32c(payload), f"{path}: bad record at {pos}"
        records.append(payload)
        pos += 16 + length
    return records


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float, float]]]:
    """tag -> [(step, value, wall_time)] of the one event file in ``logdir``."""
    from tensorboardX.proto.event_pb2 import Event

    files = sorted(logdir.glob("events.out.tfevents.*"))
    assert len(files) == 1, f"{logdir}: {[f.name for f in files]}"
    records = read_records(files[0])
    first = Event.FromString(records[0])
    assert first.file_version == "brain.Event:2"  # what TensorBoard looks for to read the rest
    scalars = defaultdict(list)
    for record in records[1:]:
        event = Event.FromString(record)
        for value in event.summary.value:
            scalars[value.tag].append((event.step, value.simple_value, event.wall_time))
    return dict(scalars)


def steps_values(scalars, tag) -> list[tuple[int, float]]:
    return [(step, value) for step, value, _ in scalars[tag]]


def silo_row(rank: int, r: int, **extra) -> dict:
    """A row as dfl.silo writes it (float32-exact values, since TensorBoard stores floats)."""
    return {"round": r, "time": 1.7e9 + 10 * r + rank, "wall_s": 0.5 * (r + 1), "emulated_s": 0.25 * (r + 1),
            "loss": 1.0 / (r + 1), "compute_s": 0.125, "compute_wall_s": 0.25 + rank, "wait_s": 0.75, "link_s": 0.5,
            "bytes_sent": 1024 * (r + 1), "bytes_received": 2048, "rejected": r % 2, "slot_wait_s": 0.0625, **extra}


def evaluation(r: int, **extra) -> dict:
    return {"round": r, "rmse": 0.5 - 0.125 * r, "eva": 0.25 * r, "local_rmse": 0.375, "consensus": 2.0 ** -r,
            "wall_s": 0.5 * (r + 1), "emulated_s": 0.25 * (r + 1), **extra}


@pytest.fixture
def tbx():
    return pytest.importorskip("tensorboardX")


def test_live_sinks_write_what_the_rows_hold(tbx, tmp_path):
    sinks = tb.open_sinks(tmp_path, rank=0, enabled=True)
    for r in range(3):
        sinks.silo_row(silo_row(0, r, epsilon=0.5 * r))
        if r in (1, 2):
            sinks.evaluation(evaluation(r, per_silo_rmse=0.25, epsilon=[0.5 * r, 1.0], epsilon_max=1.0))
    sinks.close()
    sinks.close()  # twice is harmless

    silo = read_scalars(tmp_path / "tensorboard" / "silo_00")
    assert steps_values(silo, "loss") == [(0, 1.0), (1, 0.5), (2, pytest.approx(1 / 3))]
    assert steps_values(silo, "round_time/compute_wall_s") == [(r, 0.25) for r in range(3)]
    assert steps_values(silo, "round_time/link_s") == [(r, 0.5) for r in range(3)]
    assert steps_values(silo, "round_time/neighbour_wait_s") == [(r, 0.25) for r in range(3)]  # 0.75 - 0.5
    assert steps_values(silo, "round_time/compute_cpu_s") == [(r, 0.125) for r in range(3)]
    assert steps_values(silo, "round_time/slot_wait_s") == [(r, 0.0625) for r in range(3)]
    assert steps_values(silo, "traffic/bytes_sent") == [(0, 1024), (1, 2048), (2, 3072)]
    assert steps_values(silo, "traffic/rejected") == [(0, 0), (1, 1), (2, 0)]
    assert steps_values(silo, "clock/emulated_s") == [(0, 0.25), (1, 0.5), (2, 0.75)]
    assert steps_values(silo, "privacy/epsilon") == [(0, 0.0), (1, 0.5), (2, 1.0)]
    assert [w for _, _, w in silo["loss"]] == [pytest.approx(1.7e9 + 10 * r) for r in range(3)]  # the row's time

    fed = read_scalars(tmp_path / "tensorboard" / "federation")
    assert steps_values(fed, "rmse") == [(1, 0.375), (2, 0.25)]
    assert steps_values(fed, "eva") == [(1, 0.25), (2, 0.5)]
    assert steps_values(fed, "consensus") == [(1, 0.5), (2, 0.25)]
    assert steps_values(fed, "per_silo_rmse") == [(1, 0.25), (2, 0.25)]
    assert steps_values(fed, "epsilon_max") == [(1, 1.0), (2, 1.0)]
    assert steps_values(fed, "clock/emulated_s") == [(1, 0.5), (2, 0.75)]
    # against emulated time, in milliseconds
    assert steps_values(fed, "vs_emulated_ms/rmse") == [(500, 0.375), (750, 0.25)]
    assert steps_values(fed, "vs_emulated_ms/local_rmse") == [(500, 0.375), (750, 0.375)]
    assert "epsilon" not in fed and "vs_emulated_ms/clock/emulated_s" not in fed  # lists and clocks stay out
    # an evaluation is stamped with the wall time of the round it ends
    assert [w for _, _, w in fed["rmse"]] == [pytest.approx(1.7e9 + 10), pytest.approx(1.7e9 + 20)]


def test_other_ranks_write_only_their_own_folder(tbx, tmp_path):
    sinks = tb.open_sinks(tmp_path, rank=3, enabled=True)
    sinks.silo_row(silo_row(3, 0))
    sinks.evaluation(evaluation(0))  # only rank 0 evaluates; elsewhere it is ignored
    sinks.close()
    assert sorted(p.name for p in (tmp_path / "tensorboard").iterdir()) == ["silo_03"]
    assert steps_values(read_scalars(tmp_path / "tensorboard" / "silo_03"), "round_time/compute_wall_s") == [(0, 3.25)]


def test_emulated_steps_only_move_forward(tbx, tmp_path):
    sinks = tb.open_sinks(tmp_path, rank=0, enabled=True)
    for r, emulated in enumerate((0.0, 0.0004, 0.002, 0.002)):  # stuck clock, then a sub-millisecond step
        sinks.evaluation(evaluation(r, emulated_s=emulated))
    sinks.close()
    fed = read_scalars(tmp_path / "tensorboard" / "federation")
    assert [s for s, _ in steps_values(fed, "rmse")] == [0, 1, 2, 3]
    assert steps_values(fed, "vs_emulated_ms/rmse") == [(0, 0.5), (2, 0.25)]


def test_disabled_sinks_import_nothing_and_write_nothing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # importing it would fail
    sinks = tb.open_sinks(tmp_path, rank=0, enabled=False)
    assert not sinks.enabled
    sinks.silo_row(silo_row(0, 0))
    sinks.evaluation(evaluation(0))
    sinks.close()
    assert list(tmp_path.iterdir()) == []


def test_a_missing_package_is_one_line_naming_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    with pytest.raises(DflError) as caught:
        tb.open_sinks(tmp_path, rank=0, enabled=True)
    message = str(caught.value)
    assert "\n" not in message and "tensorboardX" in message and "pip install 'dfl[tensorboard]'" in message
    assert not (tmp_path / "tensorboard").exists()

    run = synthetic_run(tmp_path / "run", silos=1, rounds=1, every=1)
    with pytest.raises(SystemExit) as exited:
        run_cli(tb.main, [str(run)])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "dfl[tensorboard]" in err and "Traceback" not in err


def synthetic_run(run: Path, *, silos: int, rounds: int, every: int) -> Path:
    """A run directory as a finished dfl run leaves it: silos/silo_NN.jsonl and metrics.jsonl."""
    (run / "silos").mkdir(parents=True)
    for rank in range(silos):
        rows = [silo_row(rank, r) for r in range(rounds)]
        (run / "silos" / f"silo_{rank:02d}.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    evals = [evaluation(r) for r in range(every - 1, rounds, every)]
    text = "".join(json.dumps(row) + "\n" for row in evals)
    (run / "metrics.jsonl").write_text(text + '{"round": 99, "rmse": 0.1')  # a torn last line, as a crash leaves
    return run


def test_converter_writes_every_silo_and_the_federation(tbx, tmp_path, capsys):
    run = synthetic_run(tmp_path / "run", silos=3, rounds=6, every=2)
    run_cli_ok(tb.main, [str(run)])
    assert "3 silos, 3 evaluations" in capsys.readouterr().out
    root = run / "tensorboard"
    assert sorted(p.name for p in root.iterdir()) == ["federation", "silo_00", "silo_01", "silo_02"]
    for rank in range(3):
        silo = read_scalars(root / f"silo_{rank:02d}")
        assert steps_values(silo, "loss") == [(r, pytest.approx(1 / (r + 1))) for r in range(6)]
        assert steps_values(silo, "round_time/compute_wall_s") == [(r, 0.25 + rank) for r in range(6)]
        assert "privacy/epsilon" not in silo  # a run without DP has none
    fed = read_scalars(root / "federation")
    assert steps_values(fed, "rmse") == [(1, 0.375), (3, 0.125), (5, -0.125)]
    assert steps_values(fed, "vs_emulated_ms/rmse") == [(500, 0.375), (1000, 0.125), (1500, -0.125)]
    assert [w for _, _, w in fed["eva"]] == [pytest.approx(1.7e9 + 10 * r) for r in (1, 3, 5)]  # silo 0's times

    stale = plant_stale_events(root / "federation")
    run_cli_ok(tb.main, [str(run)])  # again: the older event files are replaced, not doubled
    assert not stale.exists() and len(read_scalars(root / "federation")["rmse"]) == 3


def plant_stale_events(logdir: Path) -> Path:
    """An older event file beside the current one (a writer started in the same second would reuse the name
    of the current one, so a test relying on it could not tell replacing from overwriting)."""
    stale = logdir / "events.out.tfevents.1000000000.oldhost"
    stale.write_bytes((logdir / next(p.name for p in logdir.iterdir())).read_bytes())
    return stale


def run_cli_ok(main, argv) -> None:
    with pytest.raises(SystemExit) as exited:
        run_cli(main, argv)
    assert exited.value.code == 0


def test_converter_out_folder_and_a_non_run(tbx, tmp_path, capsys):
    run = synthetic_run(tmp_path / "run", silos=1, rounds=2, every=1)
    out = tmp_path / "elsewhere"
    run_cli_ok(tb.main, [str(run), "--out", str(out)])
    assert steps_values(read_scalars(out / "silo_00"), "traffic/bytes_received") == [(0, 2048), (1, 2048)]
    assert not (run / "tensorboard").exists()
    with pytest.raises(SystemExit) as exited:
        run_cli(tb.main, [str(tmp_path / "nothing")])
    assert exited.value.code == 2 and "no metrics.jsonl" in capsys.readouterr().err


def test_resume_rewrites_the_event_files_from_the_kept_rows(tbx, tmp_path):
    silo_path, metrics_path = tmp_path / "silos" / "silo_00.jsonl", tmp_path / "metrics.jsonl"
    silo_log, metrics_log = JsonlSink(silo_path), JsonlSink(metrics_path)
    sinks = tb.open_sinks(tmp_path, rank=0, enabled=True)
    for r in range(5):  # the first attempt reached round 4, its last checkpoint was round 2
        for log, sink, row in ((silo_log, sinks.silo_row, silo_row(0, r)), (metrics_log, sinks.evaluation,
                                                                          evaluation(r))):
            log.write(row)
            sink(row)
    sinks.close()
    silo_log.close()
    metrics_log.close()

    stale = [plant_stale_events(tmp_path / "tensorboard" / name) for name in ("silo_00", "federation")]
    JsonlSink(silo_path, keep_through_round=2).close()  # what dfl.silo does on resume, before the sinks
    JsonlSink(metrics_path, keep_through_round=2).close()
    sinks = tb.open_sinks(tmp_path, rank=0, enabled=True, resume=True)
    for r in (3, 4):
        sinks.silo_row(silo_row(0, r, loss=10.0))  # the resumed rounds differ from the lost ones
        sinks.evaluation(evaluation(r, rmse=2.0))
    sinks.close()

    assert not any(path.exists() for path in stale)
    silo = read_scalars(tmp_path / "tensorboard" / "silo_00")  # one event file: the older ones are gone
    assert steps_values(silo, "loss") == [(0, 1.0), (1, 0.5), (2, pytest.approx(1 / 3)), (3, 10.0), (4, 10.0)]
    fed = read_scalars(tmp_path / "tensorboard" / "federation")
    assert steps_values(fed, "rmse") == [(0, 0.5), (1, 0.375), (2, 0.25), (3, 2.0), (4, 2.0)]
    assert [s for s, _ in steps_values(fed, "vs_emulated_ms/rmse")] == [250, 500, 750, 1000, 1250]


def test_tensorboard_itself_reads_the_files(tbx, tmp_path):
    accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    run = synthetic_run(tmp_path / "run", silos=2, rounds=4, every=2)
    tb.convert(run)
    acc = accumulator.EventAccumulator(str(run / "tensorboard" / "federation"))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("rmse")] == [(1, 0.375), (3, 0.125)]
    assert [e.step for e in acc.Scalars("vs_emulated_ms/eva")] == [500, 1000]
    acc = accumulator.EventAccumulator(str(run / "tensorboard" / "silo_01"))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("round_time/neighbour_wait_s")] == [(r, 0.25) for r in range(4)]
