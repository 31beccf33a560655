"""Run configuration: a TOML file of sections, validated before anything runs.

Every key has a type and a range; an unknown section or key, a wrong type or an out-of-range
value raises :class:`ConfigError` with one line naming the key (``algorithm.k: must be an
integer >= 1, got 0``). ``--set section.key=value`` overrides (value in TOML syntax; bare words
are strings). The commented examples in ``configs/`` list every key.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration problem, with a one-line message naming the key."""


def _field(default, *, lo=None, hi=None, lo_open=False, choices=None, doc=""):
    """A config key: its default, bounds (``lo``, exclusive if ``lo_open``; ``hi``) or choices."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "doc": doc}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


TASKS = ("mbb", "inverter", "gripper")


@dataclasses.dataclass
class TaskConfig:
    name: str = _field("mbb", choices=TASKS, doc="structural benchmark")
    nelx: int = _field(60, lo=4, doc="elements along x")
    nely: int = _field(20, lo=2, doc="elements along y")
    volfrac: float = _field(0.3, lo=0.0, hi=1.0, lo_open=True, doc="volume-fraction limit")
    volume_objective: bool = _field(False, doc="add the volume fraction as a second objective")


@dataclasses.dataclass
class GenotypeConfig:
    n_max: int = _field(32, lo=4, doc="node slots per design")
    d_max: float = _field(0.4, lo=0.0, hi=1.0, lo_open=True, doc="edge-rule threshold")
    th_max: float = _field(3.0, lo=0.0, lo_open=True, doc="maximum beam thickness (elements)")
    n_init: int = _field(20, lo=1, doc="alive free nodes of the initial designs")


@dataclasses.dataclass
class AlgorithmConfig:
    pop_size: int = _field(100, lo=2, doc="N, survivors per generation")
    n_offspring: int = _field(100, lo=1, doc="offspring per generation")
    k: int = _field(3, lo=1, doc="neighbours in the competition fitness")
    kappa: int = _field(2, lo=1, doc="tournament size")
    p_crossover: float = _field(0.5, lo=0.0, hi=1.0)
    p_position: float = _field(0.4, lo=0.0, hi=1.0)
    p_w_d: float = _field(0.2, lo=0.0, hi=1.0)
    p_w_th: float = _field(0.2, lo=0.0, hi=1.0)
    p_add: float = _field(0.1, lo=0.0, hi=1.0)
    p_remove: float = _field(0.1, lo=0.0, hi=1.0)
    p_split: float = _field(0.05, lo=0.0, hi=1.0)
    sigma_position: float = _field(0.05, lo=0.0)
    sigma_w_d: float = _field(0.1, lo=0.0)
    sigma_w_th: float = _field(0.1, lo=0.0)
    gradient_steps: int = _field(0, lo=0, doc="optax steps on each offspring (0: off)")
    gradient_lr: float = _field(0.01, lo=0.0, lo_open=True, doc="Adam learning rate")


@dataclasses.dataclass
class DescriptorConfig:
    features: list = _field([], doc="feature names; empty: the 10-D default")


@dataclasses.dataclass
class BudgetConfig:
    generations: int = _field(50, lo=1, doc="generations to run")


@dataclasses.dataclass
class RunConfig:
    seed: int = _field(0, lo=0)
    out: str = _field("runs/mbb", doc="run folder")
    log_every: int = _field(1, lo=1, doc="generations between HDF5 records")
    checkpoint_every: int = _field(10, lo=1, doc="generations between checkpoints")
    progress: bool = _field(True, doc="show a progress bar")


@dataclasses.dataclass
class Config:
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    genotype: GenotypeConfig = dataclasses.field(default_factory=GenotypeConfig)
    algorithm: AlgorithmConfig = dataclasses.field(default_factory=AlgorithmConfig)
    descriptor: DescriptorConfig = dataclasses.field(default_factory=DescriptorConfig)
    budget: BudgetConfig = dataclasses.field(default_factory=BudgetConfig)
    run: RunConfig = dataclasses.field(default_factory=RunConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """The resolved configuration as TOML (what the run folder stores)."""
        lines = []
        for section, values in self.to_dict().items():
            lines.append(f"[{section}]")
            lines += [f"{key} = {_toml_value(v)}" for key, v in values.items()]
            lines.append("")
        return "\n".join(lines)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _check_value(where: str, field: dataclasses.Field, value: Any, hint) -> Any:
    meta = field.metadata
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {value!r}")
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {value!r}")
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: must be a number, got {value!r}")
        value = float(value)
    elif hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {value!r}")
    elif hint is list:
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise ConfigError(f"{where}: must be a list of strings, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value <= lo if meta.get("lo_open") else value < lo):
        bound = f"> {lo}" if meta.get("lo_open") else f">= {lo}"
        rng = f"{bound} and <= {hi}" if hi is not None else bound
        raise ConfigError(f"{where}: must be {rng}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: must be <= {hi}, got {value!r}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: must be one of {list(choices)}, got {value!r}")
    return value


def from_dict(data: dict) -> Config:
    """Validated :class:`Config` from a nested dict (missing keys take their defaults)."""
    if not isinstance(data, dict):
        raise ConfigError("the configuration must be a table of sections")
    sections = {f.name: f for f in dataclasses.fields(Config)}
    built = {}
    for name, values in data.items():
        if name not in sections:
            raise ConfigError(f"{name}: unknown section (known: {', '.join(sections)})")
        if not isinstance(values, dict):
            raise ConfigError(f"{name}: must be a section [{name}], got {values!r}")
        cls = sections[name].default_factory
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in fields:
                raise ConfigError(f"{name}.{key}: unknown key (known: {', '.join(fields)})")
            kwargs[key] = _check_value(f"{name}.{key}", fields[key], value, hints[key])
        built[name] = cls(**kwargs)
    config = Config(**built)
    _check_cross(config)
    return config


def _check_cross(config: Config) -> None:
    a = config.algorithm
    if a.k >= a.pop_size + a.n_offspring:
        raise ConfigError(f"algorithm.k: must be < pop_size + n_offspring, got {a.k}")
    if config.descriptor.features:
        from pdns_jax.descriptors import REGISTRY

        unknown = [f for f in config.descriptor.features if f not in REGISTRY]
        if unknown:
            raise ConfigError(
                f"descriptor.features: unknown {unknown} (known: {', '.join(REGISTRY)})"
            )


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"section.key=value"`` → (``["section", "key"]``, value parsed as TOML, else a string)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected section.key=value")
    path, raw = text.split("=", 1)
    keys = path.strip().split(".")
    if len(keys) != 2 or not all(keys):
        raise ConfigError(f"--set {text}: the key must be section.key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return keys, value


def load(path, overrides=()) -> Config:
    """Read, override and validate a TOML configuration file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as err:
        raise ConfigError(f"cannot read config file {path}: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    for text in overrides:
        (section, key), value = parse_override(text)
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise ConfigError(f"--set {section}.{key}: {section} is not a section")
        data[section][key] = value
    return from_dict(data)
