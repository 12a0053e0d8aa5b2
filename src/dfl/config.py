"""Run configuration: frozen dataclasses loaded from YAML, with dotted overrides.

    cfg = load_config("launch/gaia.yaml", overrides=["train.rounds=50", "links.mode=none"])

Unknown keys and bad values raise :class:`~dfl.errors.DflError` naming the
dotted key (``links.core_gbps must be > 0``). A file that is not a UTF-8 YAML
mapping (empty, a list, binary, UTF-16, a directory) or that gives a key twice
is refused the same way, on one line naming the file and, where yaml knows it,
the line. :func:`dump` writes the resolved config back as YAML, which is what a
run directory keeps as ``config.yaml``.
"""

from __future__ import annotations

import codecs
import dataclasses
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from dfl.errors import DflError


def _positive(key: str, value: float) -> None:
    if not value > 0:
        raise DflError(f"{key} must be > 0, got {value}")


def _choice(key: str, value, choices: tuple) -> None:
    if value not in choices:
        raise DflError(f"{key} must be one of {', '.join(map(str, choices))}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class TopologyConfig:
    """Which silos exist and how they are wired."""

    name: str = "gaia"  # built-in name or path to a .gml file
    overlay: str = "ring"  # ring | mst | mbst | star | complete | multigraph
    t_max: int = 5  # multigraph: the most rounds between two uses of an edge (n(i,j) <= t_max)

    def __post_init__(self) -> None:
        _choice("topology.overlay", self.overlay, ("ring", "mst", "mbst", "star", "complete", "multigraph"))
        if self.t_max < 1:
            raise DflError(f"topology.t_max must be an integer >= 1, got {self.t_max!r}")


@dataclass(frozen=True, kw_only=True)
class LinksConfig:
    """The emulated link layer (see ``dfl.delay`` for the model)."""

    mode: str = "emulate"  # emulate: delay messages as d_o says; none: deliver at once
    access_up_gbps: float = 10.0
    access_dn_gbps: float = 10.0
    core_gbps: float = 1.0
    compute_ms: float | None = None  # Tc per local step; None = measure each silo's CPU time

    def __post_init__(self) -> None:
        _choice("links.mode", self.mode, ("emulate", "none"))
        for key in ("access_up_gbps", "access_dn_gbps", "core_gbps"):
            _positive(f"links.{key}", getattr(self, key))
        if self.compute_ms is not None and self.compute_ms < 0:
            raise DflError(f"links.compute_ms must be >= 0 or null, got {self.compute_ms}")


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    name: str = "fadnet"  # fadnet | dronet
    # group: GroupNorm, no running statistics (the default: measured best, see README);
    # batch: BatchNorm, statistics recalibrated federatedly for evaluation;
    # local: BatchNorm whose statistics and affine parameters stay on each silo (FedBN)
    norm: str = "group"

    def __post_init__(self) -> None:
        _choice("model.name", self.name, ("fadnet", "dronet"))
        _choice("model.norm", self.norm, ("batch", "group", "local"))


@dataclass(frozen=True, kw_only=True)
class DataConfig:
    """Where frames come from and how they are split among silos."""

    format: str = "synth"  # synth | dronet | npz | sim
    root: str = "data/synth"
    train: str = "training"  # relative to root
    test: str = "testing"
    # frames held out from training (other sequences than data.train's), relative to root, or null: scored at every
    # evaluation (val_rmse), and the run delivers the evaluated model that scored best on them (model.pt, summary)
    validation: str | None = None
    # by_sequence | iid | dirichlet: one folder split among silos (emulation on one machine);
    # local: each silo's data is its own folder (data.silos, or a {rank}/{name} placeholder in data.root),
    # holding data.train (and data.test, its own test set); a silo never opens another silo's files
    partition: str = "by_sequence"
    silos: list[str] | None = None  # partition local: each silo's folder, in rank order
    alpha: float = 0.5  # Dirichlet concentration
    input_size: int = 200
    channels: int = 1
    synth_frames: int = 500  # frames per silo when format is synth and the set is generated
    synth_test_frames: int = 600
    synth_seed: int = 0
    synth_sequences: int | None = None  # sequences to generate; None = one per silo

    def __post_init__(self) -> None:
        _choice("data.format", self.format, ("synth", "dronet", "npz", "sim"))
        _choice("data.partition", self.partition, ("by_sequence", "iid", "dirichlet", "local"))
        if self.partition == "local":
            if self.format == "synth":
                raise DflError("data.partition local needs recorded data (dronet, npz, sim); generate a synthetic "
                               "set with python -m dfl.data.synth and give each silo its folder")
            if self.silos is None and "{rank}" not in self.root and "{name}" not in self.root:
                raise DflError("data.partition local needs data.silos (one folder per silo) or a {rank} or {name} "
                               f"placeholder in data.root, got data.root {self.root!r}")
            if self.silos is not None and not self.silos:
                raise DflError("data.silos must list one folder per silo")
        elif self.silos is not None:
            raise DflError(f"data.silos is only for data.partition local (got partition {self.partition!r})")
        if self.validation is not None and os.path.normpath(self.validation) in ("", ".", *(
                os.path.normpath(split) for split in (self.train, self.test))):
            raise DflError(f"data.validation {self.validation!r}: must be a folder of its own under data.root, "
                           f"not data.train ({self.train!r}), data.test ({self.test!r}) or data.root itself")
        if self.validation is not None and (self.partition == "local" or self.format == "synth"):
            raise DflError(f"data.validation {self.validation!r}: a validation folder is read beside data.train under "
                           "data.root; it needs recorded data in one folder (not data.partition local, not format synth)")
        _choice("data.channels", self.channels, (1, 3))
        _positive("data.alpha", self.alpha)
        if self.input_size < 16:
            raise DflError(f"data.input_size must be >= 16, got {self.input_size}")
        for key in ("synth_frames", "synth_test_frames"):
            _positive(f"data.{key}", getattr(self, key))
        if self.synth_sequences is not None:
            _positive("data.synth_sequences", self.synth_sequences)


@dataclass(frozen=True, kw_only=True)
class AugmentConfig:
    """Training-time augmentation, the same in CLL, SFL and DFL (``dfl.data.augment``)."""

    flip: bool = False  # mirror with the angle negated
    brightness: float = 0.0  # +- fraction
    contrast: float = 0.0  # +- fraction
    shift: float = 0.0  # up to this fraction of the width, sideways
    shift_angle: float = 0.0  # radians added per image width shifted right

    def __post_init__(self) -> None:
        for key in ("brightness", "contrast", "shift"):
            value = getattr(self, key)
            if not 0.0 <= value < 1.0:
                raise DflError(f"train.augment.{key} must be in [0, 1), got {value}")


@dataclass(frozen=True, kw_only=True)
class DpConfig:
    """Differentially private local steps (DP-SGD, through opacus; see ``dfl.privacy``)."""

    enabled: bool = False
    noise_multiplier: float = 1.0  # sigma: the Gaussian noise's std over the clipping bound
    max_grad_norm: float = 1.0  # C: every sample's gradient is clipped to this L2 norm
    delta: float = 1e-5  # the spent epsilon is reported at this delta

    def __post_init__(self) -> None:
        if self.noise_multiplier < 0:
            raise DflError(f"train.dp.noise_multiplier must be >= 0, got {self.noise_multiplier}")
        _positive("train.dp.max_grad_norm", self.max_grad_norm)
        if not 0.0 < self.delta < 1.0:
            raise DflError(f"train.dp.delta must be in (0, 1), got {self.delta}")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    rounds: int = 100
    local_steps: int = 1
    batch_size: int = 32
    algorithm: str = "adam"  # adam | sgd | qgm | gt (see dfl.optim)
    lr: float = 1e-3  # peak learning rate
    momentum: float = 0.9  # sgd, qgm and the local parameters of qgm/gt
    optimizer_state: str = "local"  # adam: keep moments on the silo (local) or clear them each round (reset)
    warmup: float = 0.0  # fraction of the run warming the learning rate up linearly
    decay: str = "constant"  # constant | cosine
    final_lr: float = 0.0  # fraction of lr left at the end of a cosine decay
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    dp: DpConfig = field(default_factory=DpConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        for key in ("rounds", "local_steps", "batch_size", "lr"):
            _positive(f"train.{key}", getattr(self, key))
        _choice("train.algorithm", self.algorithm, ("adam", "sgd", "qgm", "gt"))
        _choice("train.optimizer_state", self.optimizer_state, ("local", "reset"))
        _choice("train.decay", self.decay, ("constant", "cosine"))
        if not 0.0 <= self.momentum < 1.0:
            raise DflError(f"train.momentum must be in [0, 1), got {self.momentum}")
        if not 0.0 <= self.warmup < 1.0:
            raise DflError(f"train.warmup must be in [0, 1), got {self.warmup}")
        if not 0.0 <= self.final_lr <= 1.0:
            raise DflError(f"train.final_lr must be in [0, 1], got {self.final_lr}")


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    every: int = 10  # evaluate the federated average every k rounds (and after the last)
    silos: list[int] | None = None  # silos with lambda_i = 1; None = all
    max_frames: int | None = None  # cap on test frames, for quick runs
    # Which silo's domain each test frame belongs to, for the per-silo protocol:
    # auto (synthetic sets know each frame's world; other sets have none), or
    # a mapping from test sequence name to the training sequence of its domain.
    domains: str | dict[str, str] = "auto"
    # local data: a test set every silo may not hold, scored for the federated model by one evaluator silo
    shared_test: str | None = None
    evaluator: int = 0

    def __post_init__(self) -> None:
        _positive("eval.every", self.every)
        if self.evaluator < 0:
            raise DflError(f"eval.evaluator must be a silo number >= 0, got {self.evaluator}")
        if isinstance(self.domains, str) and self.domains not in ("auto", "none"):
            raise DflError(f"eval.domains must be auto, none or a mapping, got {self.domains!r}")
        if self.silos is not None and not self.silos:
            raise DflError("eval.silos must list at least one silo, or be null for all")
        if self.silos is not None and len(set(self.silos)) != len(self.silos):
            twice = sorted({s for s in self.silos if self.silos.count(s) > 1})
            raise DflError(f"eval.silos lists silo {twice[0]} more than once")
        if self.max_frames is not None:
            _positive("eval.max_frames", self.max_frames)


@dataclass(frozen=True, kw_only=True)
class CheckpointConfig:
    every: int = 10  # per-silo checkpoint every k rounds; 0 = never
    keep: int = 2  # complete checkpoints kept per silo

    def __post_init__(self) -> None:
        if self.every < 0:
            raise DflError(f"checkpoint.every must be >= 0, got {self.every}")
        _positive("checkpoint.keep", self.keep)


@dataclass(frozen=True, kw_only=True)
class CommConfig:
    timeout_s: float = 30.0  # a neighbour silent this long fails the round
    max_bad_messages: int = 3  # consecutive unusable messages from one peer before the run aborts
    compression: str = "none"  # none (float32) | bf16 | fp16 | int8: what goes on the wire (dfl.compress)

    def __post_init__(self) -> None:
        _positive("comm.timeout_s", self.timeout_s)
        _positive("comm.max_bad_messages", self.max_bad_messages)
        _choice("comm.compression", self.compression, ("none", "bf16", "fp16", "int8"))


@dataclass(frozen=True, kw_only=True)
class SflConfig:
    """Server-based FL only (``dfl.sfl``)."""

    weighting: str = "uniform"  # uniform | samples: how the server weighs client updates

    def __post_init__(self) -> None:
        _choice("sfl.weighting", self.weighting, ("uniform", "samples"))


@dataclass(frozen=True, kw_only=True)
class OutputConfig:
    dir: str = "runs/latest"
    log_every: int = 0  # per-round status lines on rank 0 (0 = only at evaluations)
    tensorboard: bool = False  # also write RUN_DIR/tensorboard/ event files (dfl.tensorboard; needs tensorboardX)


@dataclass(frozen=True, kw_only=True)
class RuntimeConfig:
    """How the silo processes share their host; nothing here changes what they compute (not in the resume hash)."""

    compute_slots: int | str = 0  # silos of one host computing at once: 0 = no limit (the scheduler shares the cores),
    # auto = one per core when they outnumber the cores (dfl.slots), or a count

    def __post_init__(self) -> None:
        value = self.compute_slots
        if value != "auto" and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise DflError(f"runtime.compute_slots must be auto or an integer >= 0, got {self.compute_slots!r}")


@dataclass(frozen=True, kw_only=True)
class Config:
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    links: LinksConfig = field(default_factory=LinksConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    sfl: SflConfig = field(default_factory=SflConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def __post_init__(self) -> None:
        if self.train.dp.enabled and self.model.norm != "group":
            raise DflError(f"train.dp needs model.norm group (per-sample gradients cannot go through BatchNorm's "
                           f"batch statistics), got {self.model.norm!r}")


# PyYAML reads YAML 1.1, whose floats need a dot and a signed exponent: there ``1e-4`` (and ``1.0e4``) is
# the *string* '1e-4', while YAML 1.2 and most people read a number. Float fields therefore also take a
# string of that exponent form, from files and --set alike (a quoted "1e-4" too, which cannot be told
# apart once loaded); any other string for a float field stays an error.
_EXPONENT_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _check_type(key: str, value, hint):
    """Coerce YAML scalars to the annotated type; refuse what does not fit."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _check_type(key, value, arg)
            except DflError as exc:
                errors.append((arg, exc))
        # a mapping given for ``str | dict`` is wrong inside: say what, not that it is no string
        for arg, exc in errors:
            if isinstance(value, typing.get_origin(arg) or arg):
                raise exc
        raise errors[0][1]
    if origin is dict:
        key_type, value_type = typing.get_args(hint)
        if not isinstance(value, dict):
            raise DflError(f"{key} must be a mapping, got {value!r}")
        return {_check_type(f"{key} key", k, key_type): _check_type(f"{key}.{k}", v, value_type)
                for k, v in value.items()}
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(value, list):
            raise DflError(f"{key} must be a list, got {value!r}")
        return [_check_type(f"{key}[{i}]", v, item) for i, v in enumerate(value)]
    if hint is bool:
        if not isinstance(value, bool):
            raise DflError(f"{key} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise DflError(f"{key} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, str) and _EXPONENT_FLOAT.fullmatch(value.strip()):
            return float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DflError(f"{key} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise DflError(f"{key} must be a string, got {value!r}")
        return value
    raise AssertionError(f"unsupported config type {hint} at {key}")


def _build(cls, data: dict, prefix: str):
    if not isinstance(data, dict):
        raise DflError(f"{prefix.rstrip('.') or 'config'} must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if key not in names:
            raise DflError(f"unknown config key '{dotted}'")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            # an empty section (``train:``) means its defaults; ``train: 0`` or ``train: []`` is refused
            kwargs[key] = _build(hint, {} if value is None else value, f"{dotted}.")
        else:
            kwargs[key] = _check_type(dotted, value, hint)
    try:
        return cls(**kwargs)
    except TypeError as exc:  # pragma: no cover - every field has a default
        raise DflError(f"{prefix.rstrip('.') or 'config'}: {exc}") from None


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping.

    Plain YAML loading keeps the last of two equal keys and drops the other without a word, so a second
    ``train:`` section (or ``lr`` twice in one) would silently lose settings.
    """

    def construct_document(self, node):
        self._refuse_duplicates(node, "", set())
        return super().construct_document(node)

    def _refuse_duplicates(self, node, prefix: str, walked: set) -> None:
        if id(node) in walked:  # an alias: its node was checked where it was anchored (and may recurse)
            return
        walked.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                self._refuse_duplicates(item, f"{prefix.rstrip('.')}[{i}].", walked)
        if not isinstance(node, yaml.MappingNode):
            return
        first_line = {}
        for key_node, value_node in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # ``<<: *base`` is there to be overridden
            name = "?"
            if isinstance(key_node, yaml.ScalarNode):
                # compare constructed keys: 1 and 0x1 are one key to the dict yaml builds, as are lr and 'lr'
                key = self.construct_object(key_node)
                name, line = str(key), key_node.start_mark.line + 1
                if key in first_line:
                    raise DflError(f"duplicate key '{prefix}{name}' on lines {first_line[key]} and {line} "
                                   "(YAML would silently keep only the last)")
                first_line[key] = line
            self._refuse_duplicates(value_node, f"{prefix}{name}.", walked)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _yaml_problem(exc: yaml.YAMLError, text: str) -> str:
    """yaml's complaint on one line, keeping its line and column (its own message spans several lines)."""
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        what = ", ".join(_one_line(part) for part in (exc.context, exc.problem) if part) or "syntax error"
        if "'\\t'" in what:
            what += " (YAML indents with spaces, not tabs)"
        return f"at line {mark.line + 1}, column {mark.column + 1}: {what}" if mark else what
    if isinstance(exc, yaml.reader.ReaderError):  # a control character; position counts characters of text
        line = text.count("\n", 0, exc.position) + 1
        code = exc.character if isinstance(exc.character, int) else ord(exc.character)
        return f"at line {line}: control character U+{code:04X} is not allowed in YAML"
    return _one_line(exc)


# Byte-order marks of the encodings a text editor may save in; UTF-32's come first, as UTF-16's are prefixes.
_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
         (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def _decode(raw: bytes) -> str:
    """The text of a config file, which must be UTF-8 (a UTF-8 byte-order mark is dropped)."""
    for bom, encoding in _BOMS:
        if raw.startswith(bom):
            raise DflError(f"is {encoding} text; a config must be UTF-8 (save it as UTF-8)")
    if b"\0" in raw:
        # UTF-16 without a byte-order mark has a zero byte beside every ASCII character
        kind = "UTF-16 text" if raw.count(b"\0") * 3 >= len(raw) else "a binary file"
        raise DflError(f"is {kind}, not a YAML text file; a config must be UTF-8")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise DflError(f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); a config must be UTF-8, "
                       "not binary, Latin-1 or UTF-16") from None


def _kind(value) -> str:
    names = {list: "a list", str: "a string", bool: "a boolean", int: "a number", float: "a number"}
    return names.get(type(value), type(value).__name__)


def _read_yaml(path: Path) -> dict:
    """The mapping of sections a config file holds; anything else is a :class:`DflError` (without the path)."""
    if path.is_dir():
        raise DflError("cannot read config (it is a directory, not a YAML file)")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DflError(f"cannot read config ({exc.strerror or exc})") from None
    text = _decode(raw)
    try:
        data = yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as exc:
        raise DflError(f"not valid YAML {_yaml_problem(exc, text)}") from None
    if data is None:  # an empty file, or only comments: more likely a mistake than a wish for every default
        raise DflError("config is empty (or only comments); write {} to run with every default")
    if not isinstance(data, dict):
        raise DflError(f"the top level of a config must be a mapping of sections (train:, data:, ...), "
                       f"not {_kind(data)}")
    return data


def _parse_value(item: str, text: str):
    """An override's value, read as YAML under the same rules as a file."""
    if not text.strip():
        return ""
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as exc:
        raise DflError(f"override '{item}': value is not valid YAML {_yaml_problem(exc, text)}") from None
    except DflError as exc:
        raise DflError(f"override '{item}': {exc}") from None


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``a.b=value`` overrides (values parsed as YAML) to a nested dict."""
    for item in overrides:
        if "=" not in item:
            raise DflError(f"override '{item}' must look like key.sub=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        node = data
        for part in parts[:-1]:
            if node.get(part) is None:  # absent, or an empty ``train:`` section
                node[part] = {}
            node = node[part]
            if not isinstance(node, dict):
                raise DflError(f"override '{item}': '{part}' is not a section")
        node[parts[-1]] = _parse_value(item, text)
    return data


def from_dict(data: dict | None, overrides: list[str] | None = None) -> Config:
    if data is not None and not isinstance(data, dict):
        raise DflError(f"config must be a mapping of sections, not {_kind(data)}")
    return _build(Config, apply_overrides(dict(data or {}), overrides or []), "")


def load_config(path: str | os.PathLike | None, overrides: list[str] | None = None) -> Config:
    """Read a YAML config (or start from defaults when ``path`` is None).

    Raises:
        DflError: on one line, prefixed with ``path``: a missing, unreadable, empty, binary or
            non-UTF-8 file, invalid YAML (with yaml's line and column), a key given twice (both lines),
            a top level that is not a mapping, or an unknown key or bad value (its dotted key).
    """
    try:
        data = {} if path is None else _read_yaml(Path(path))
        return from_dict(data, overrides)
    except DflError as exc:
        raise DflError(f"{path}: {exc}" if path else str(exc)) from None


def to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def dump(cfg: Config, path: str | os.PathLike) -> None:
    """Write the resolved config as YAML, atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    os.replace(tmp, path)
