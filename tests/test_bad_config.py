"""Malformed config files, each kind refused on one line naming the file and, where there is one, the line and key.

Every case is written to ``tmp_path`` and read with :func:`dfl.config.load_config`; a few go through
``dfl run`` (``cli.main`` under ``run_cli``) too, for exit code 2 and a single stderr line. CLL must
refuse bad data before it makes ``output.dir``, so a refused run leaves no folder behind.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from dfl import cli, cll, config
from dfl.errors import DflError, run_cli

from conftest import REPO, SQUARE

HMB = REPO / "tests" / "data" / "udacity_hmb3" / "HMB_3_sample"


def write(tmp_path: Path, content: str | bytes, name: str = "run.yaml") -> Path:
    path = tmp_path / name
    if isinstance(content, str):
        content = content.encode("utf-8")
    path.write_bytes(content)
    return path


def refused(path: Path, overrides: list[str] | None = None) -> str:
    """load_config's one-line message for ``path``, which must name the file."""
    with pytest.raises(DflError) as info:
        config.load_config(path, overrides)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    return message


def one_line_error(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        run_cli(main, argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


# ------------------------------------------------------------------------------------------------ duplicate keys

DUPLICATES = {
    "two train sections": ("train:\n  rounds: 3\ndata:\n  alpha: 1.0\ntrain:\n  lr: 0.1\n", "train", 1, 5),
    "lr twice in one section": ("train:\n  lr: 0.1\n  rounds: 3\n  lr: 0.2\n", "train.lr", 2, 4),
    "nested key twice": ("train:\n  augment:\n    flip: true\n    shift: 0.1\n    flip: false\n",
                         "train.augment.flip", 3, 5),
    "flow mapping": ("links: {core_gbps: 1.0, mode: none, core_gbps: 2.0}\n", "links.core_gbps", 1, 1),
    "inside eval.domains": ("eval:\n  domains:\n    HMB_1: silo_01\n    HMB_1: silo_02\n", "eval.domains.HMB_1", 3, 4),
    "quoted and plain": ("comm:\n  timeout_s: 5\n  'timeout_s': 6\n", "comm.timeout_s", 2, 3),
}


@pytest.mark.parametrize("case", list(DUPLICATES))
def test_duplicate_key_names_the_key_and_both_lines(case, tmp_path):
    text, key, first, second = DUPLICATES[case]
    message = refused(write(tmp_path, text))
    assert f"duplicate key '{key}' on lines {first} and {second}" in message


def test_merge_keys_are_not_duplicates(tmp_path):
    # ``<<: *base`` is meant to be overridden; only the section that names a key twice itself is refused
    text = "links: &base\n  core_gbps: 2.0\n  mode: none\ncomm:\n  timeout_s: 4\n"
    assert config.load_config(write(tmp_path, text)).links.core_gbps == 2.0


def test_duplicate_key_through_dfl_run(tmp_path, capsys):
    path = write(tmp_path, "train:\n  rounds: 3\ntrain:\n  rounds: 4\n")
    err = one_line_error(cli.main, ["run", str(path)], capsys)
    assert str(path) in err and "duplicate key 'train' on lines 1 and 3" in err


# -------------------------------------------------------------------------------------- the top level and file

@pytest.mark.parametrize("text, kind", [
    ("- train\n- data\n", "a list"),
    ("[1, 2]\n", "a list"),
    ("42\n", "a number"),
    ("just some words\n", "a string"),
    ("true\n", "a boolean"),
])
def test_top_level_must_be_a_mapping(text, kind, tmp_path):
    message = refused(write(tmp_path, text))
    assert "top level of a config must be a mapping" in message and message.endswith(kind)


@pytest.mark.parametrize("text", ["", "\n\n", "# nothing but a comment\n", "---\n"])
def test_empty_file(text, tmp_path):
    assert "config is empty" in refused(write(tmp_path, text))


def test_explicit_empty_mapping_means_defaults(tmp_path):
    assert config.load_config(write(tmp_path, "{}\n")) == config.load_config(None)


def test_directory_and_missing_file(tmp_path):
    folder = tmp_path / "dir.yaml"
    folder.mkdir()
    assert "is a directory" in refused(folder)
    assert "cannot read config (No such file or directory)" in refused(tmp_path / "nope.yaml")


@pytest.mark.parametrize("content, fragment", [
    (bytes(range(256)), "binary file"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary file"),
    (b"\x80\x81\x82\xfa", "not UTF-8 text (byte 0x80 on line 1)"),
])
def test_binary_file(content, fragment, tmp_path):
    message = refused(write(tmp_path, content))
    assert fragment in message and "UTF-8" in message


ASCII = "train:\n  rounds: 3\noutput:\n  dir: runs/cafe\n"  # only the encoding is wrong
ACCENT = "train:\n  rounds: 3\n  algorithm: caf\u00e9\n"


@pytest.mark.parametrize("text, encoding, fragment", [
    (ASCII, "utf-16", "UTF-16"),  # with a byte-order mark, as Windows editors save it
    (ASCII, "utf-16-le", "UTF-16"),  # without one
    (ASCII, "utf-16-be", "UTF-16"),
    (ASCII, "utf-32", "UTF-32"),
    (ACCENT, "latin-1", "byte 0xe9 on line 3"),
    (ACCENT, "cp1252", "byte 0xe9 on line 3"),
])
def test_non_utf8_file(text, encoding, fragment, tmp_path):
    message = refused(write(tmp_path, text.encode(encoding)))
    assert fragment in message and "must be UTF-8" in message


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    cfg = config.load_config(write(tmp_path, "\ufefftrain:\n  rounds: 7\n"))
    assert cfg.train.rounds == 7


def test_utf16_through_dfl_run(tmp_path, capsys):
    path = write(tmp_path, "train:\n  rounds: 3\n".encode("utf-16"))
    err = one_line_error(cli.main, ["run", str(path)], capsys)
    assert str(path) in err and "UTF-16" in err and "UTF-8" in err


# ---------------------------------------------------------------------------------------- YAML syntax and tabs

@pytest.mark.parametrize("text, where", [
    ("train:\n\trounds: 3\n", "line 2, column 1"),
    ("data:\n  root: x\n  alpha: 0.5\n\t  channels: 3\n", "line 4, column 1"),
    ("train:\n  rounds: 3\n  augment:\n  \tflip: true\n", "line 4, column 3"),
])
def test_tab_keeps_line_and_column(text, where, tmp_path):
    message = refused(write(tmp_path, text))
    assert "not valid YAML" in message and f"at {where}:" in message and "tab" in message


@pytest.mark.parametrize("text, line", [
    ("train: [1, 2\n", 2),
    ("train:\n  rounds: 3\n lr: 0.1\n", 3),
    ("train:\n  rounds: 3\n---\ndata: {}\n", 3),
    ("train:\n  lr: \x07\n", 2),
])
def test_yaml_errors_keep_the_line(text, line, tmp_path):
    message = refused(write(tmp_path, text))
    assert "not valid YAML" in message and f"line {line}" in message


def test_tab_through_dfl_run(tmp_path, capsys):
    path = write(tmp_path, "train:\n  rounds: 3\n\tlr: 0.1\n")
    err = one_line_error(cli.main, ["run", str(path)], capsys)
    assert str(path) in err and "line 3, column 1" in err


def test_bad_override_value_is_one_line(tmp_path):
    message = refused(write(tmp_path, "train:\n  rounds: 3\n"), ["train.lr=[1"])
    assert "override 'train.lr=[1'" in message and "not valid YAML" in message


# ---------------------------------------------------------------------------------- numbers, booleans, choices

@pytest.mark.parametrize("key, text, value", [
    ("train.lr", "1e-4", 1e-4),
    ("train.lr", "3E-4", 3e-4),
    ("train.lr", "1.0e3", 1e3),  # a dot but no sign in the exponent: a string to YAML 1.1 as well
    ("train.warmup", "5e-2", 0.05),
    ("links.core_gbps", "5e+2", 500.0),
    ("links.compute_ms", "2e0", 2.0),  # float | None
    ("comm.timeout_s", "1.5e1", 15.0),
    ("data.alpha", ".5e1", 5.0),
])
def test_exponent_floats_accepted(key, text, value, tmp_path):
    section, name = key.split(".")
    path = write(tmp_path, f"{section}:\n  {name}: {text}\n")
    from_file = config.load_config(path)
    from_override = config.load_config(None, [f"{key}={text}"])
    for cfg in (from_file, from_override):
        got = getattr(getattr(cfg, section), name)
        assert isinstance(got, float) and got == pytest.approx(value)


@pytest.mark.parametrize("key, text, message", [
    ("train.lr", "fast", "train.lr must be a number, got 'fast'"),
    ("train.lr", "1e", "train.lr must be a number, got '1e'"),
    ("train.lr", "e-4", "train.lr must be a number, got 'e-4'"),
    ("train.lr", "1e-4x", "train.lr must be a number, got '1e-4x'"),
    ("links.core_gbps", "nan", "links.core_gbps must be a number, got 'nan'"),
    ("train.rounds", "1e3", "train.rounds must be an integer"),  # only float fields take the exponent form
])
def test_non_numbers_stay_errors(key, text, message, tmp_path):
    section, name = key.split(".")
    assert message in refused(write(tmp_path, f"{section}:\n  {name}: {text}\n"))
    with pytest.raises(DflError, match=message.replace(".", r"\.")):
        config.load_config(None, [f"{key}={text}"])


@pytest.mark.parametrize("text, message", [
    ("train:\n  augment:\n    flip: 'True'\n", "train.augment.flip must be true or false, got 'True'"),
    ("train:\n  augment:\n    flip: \"false\"\n", "train.augment.flip must be true or false, got 'false'"),
    ("train:\n  augment:\n    flip: 1\n", "train.augment.flip must be true or false, got 1"),
    ("topology:\n  overlay: 5\n", "topology.overlay must be a string, got 5"),
    ("links:\n  mode: 1\n", "links.mode must be a string, got 1"),
    ("train:\n  algorithm: 1.5\n", "train.algorithm must be a string, got 1.5"),
    ("model:\n  name: true\n", "model.name must be a string, got True"),
    ("data:\n  partition: 0\n", "data.partition must be a string, got 0"),
    ("eval:\n  domains:\n    3: silo_01\n", "eval.domains key must be a string, got 3"),
    ("train: 0\n", "train must be a mapping, got 0"),
    ("train: []\n", "train must be a mapping, got []"),
    ("data: ''\n", "data must be a mapping, got ''"),
])
def test_wrong_types_name_the_key(text, message, tmp_path):
    assert message in refused(write(tmp_path, text))


def test_empty_section_means_defaults_and_takes_overrides(tmp_path):
    cfg = config.load_config(write(tmp_path, "train:\ndata:\n"), ["train.rounds=4"])
    assert cfg.train.rounds == 4 and cfg.data == config.DataConfig()


# --------------------------------------------------------------------------------------------------------- CLL

def cll_config(tmp_path: Path, test_split: str) -> tuple[Path, Path]:
    """A tiny dronet-format CLL config whose training split exists; the test split may not."""
    root = tmp_path / "data"
    shutil.copytree(HMB, root / "training")
    out = tmp_path / "runs" / "cll"
    text = (f"topology:\n  name: {SQUARE}\nmodel:\n  name: dronet\n"
            f"data:\n  format: dronet\n  root: {root}\n  test: {test_split}\n  input_size: 32\n"
            f"train:\n  rounds: 1\n  batch_size: 4\noutput:\n  dir: {out}\n")
    return write(tmp_path, text, "cll.yaml"), out


def test_cll_refused_data_leaves_no_run_folder(tmp_path, capsys):
    path, out = cll_config(tmp_path, test_split="missing")
    with pytest.raises(DflError):
        cll.train_cll(config.load_config(path), steps=1)
    assert not out.exists() and not out.parent.exists()
    one_line_error(cll.main, ["--config", str(path), "--steps", "1"], capsys)
    assert not out.parent.exists()


def test_cll_missing_data_folder_leaves_no_run_folder(tmp_path):
    out = tmp_path / "out"
    cfg = config.from_dict({"topology": {"name": str(SQUARE)}, "output": {"dir": str(out)},
                            "data": {"format": "dronet", "root": str(tmp_path / "no-data")}})
    with pytest.raises(DflError):
        cll.train_cll(cfg, steps=1)
    assert not out.exists()


def test_cll_output_dir_that_is_a_file(tmp_path):
    path, out = cll_config(tmp_path, test_split="training")
    out.parent.mkdir(parents=True)
    out.write_text("not a folder")
    with pytest.raises(DflError, match="is a file"):
        cll.train_cll(config.load_config(path), steps=1)


def test_cll_good_data_writes_the_run(tmp_path):
    path, out = cll_config(tmp_path, test_split="training")
    summary = cll.train_cll(config.load_config(path), steps=2, eval_every=2)
    assert summary["steps"] == 2
    assert {p.name for p in out.iterdir()} >= {"config.yaml", "metrics.jsonl", "model.pt", "summary.json"}
