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


def _field(default, *, lo=None, hi=None, lo_open=False, choices=None, points=0, doc=""):
    """A config key: its default, bounds (``lo``, exclusive if ``lo_open``; ``hi``) or choices;
    ``points = n``: a list of number lists of length n (``[x, y]`` pairs, ``[x, y, d]``
    triples) instead of a list of strings."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "points": points,
            "doc": doc}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


TASKS = ("mbb", "inverter", "gripper", "grasp")


@dataclasses.dataclass
class TaskConfig:
    name: str = _field("mbb", choices=TASKS, doc="structural benchmark, or grasp")
    nelx: int = _field(60, lo=4, doc="elements along x (grasp: over the domain width)")
    nely: int = _field(20, lo=2, doc="elements along y (grasp: over the domain height)")
    volfrac: float = _field(0.3, lo=0.0, hi=1.0, lo_open=True, doc="volume-fraction limit")
    volume_objective: bool = _field(False, doc="add the volume fraction as a second objective")
    cover_penal: float = _field(3.0, lo=1.0, hi=5.0,
                                doc="structural tasks: stiffness exponent p of a graph design's "
                                    "partly covered elements (E = E_min + cover^p (E0 - E_min))")


@dataclasses.dataclass
class GenotypeConfig:
    n_max: int = _field(32, lo=4, doc="node slots per design")
    d_max: float = _field(0.4, lo=0.0, hi=1.0, lo_open=True, doc="edge-rule threshold")
    th_max: float = _field(3.0, lo=0.0, lo_open=True, doc="maximum beam thickness (elements)")
    n_init: int = _field(20, lo=1, doc="alive free nodes of the initial designs")
    init: str = _field("uniform", choices=("uniform", "chains"),
                       doc="initial node positions: uniform, or along chains between the "
                           "boundary-condition nodes")
    hooks: float = _field(0.0, lo=0.0, hi=1.0,
                          doc="grasp: share of the initial population drawn as hooks instead "
                              "(one chain from F to S through the symmetry wall behind the "
                              "objects; 0: the paper's initialisation)")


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
class GraspConfig:
    """The grasp task's shared set-up (``docs/scenes.md``): domain, boundary nodes, gripper."""

    x0: float = _field(0.0, doc="domain: left edge, the finger's base (mm)")
    y0: float = _field(-18.0, doc="domain: bottom edge, the plane of symmetry (mm)")
    width: float = _field(50.0, lo=0.0, lo_open=True, doc="domain width along x (mm)")
    height: float = _field(26.0, lo=0.0, lo_open=True, doc="domain height along y (mm)")
    fixed_x: float = _field(0.0, doc="boundary node F, fixed (mm)")
    fixed_y: float = _field(8.0)
    sliding_x: float = _field(0.0, doc="boundary node S, driven by delta_y (mm)")
    sliding_y: float = _field(-6.0)
    pad_radius: float = _field(1.0, lo=0.0, lo_open=True,
                               doc="mesh nodes within this distance of F and S are driven (mm)")
    delta_y: float = _field(5.0, lo=0.0, doc="closing stroke of S towards the symmetry plane (mm)")
    clearance: float = _field(0.5, lo=0.0, doc="admissible region's gap to objects and wall (mm)")
    E: float = _field(1.5, lo=0.0, lo_open=True, doc="gripper Young's modulus (MPa)")
    nu: float = _field(0.45, lo=0.0, hi=0.499, doc="gripper Poisson's ratio")
    thickness: float = _field(20.0, lo=0.0, lo_open=True, doc="out-of-plane thickness (mm)")
    dhat_rel: float = _field(0.1, lo=0.0, lo_open=True, hi=1.0,
                             doc="barrier reach relative to the element size")
    soft_radial: int = _field(16, lo=2, doc="soft objects: elements across the radius")
    cover_penal: float = _field(3.0, lo=1.0, hi=5.0,
                                doc="stiffness of a partly covered element: E rho^cover_penal")
    newton_rtol: float = _field(1e-8, lo=0.0, lo_open=True, doc="Newton relative tolerance")
    extrapolate: bool = _field(True, doc="start each load step's Newton solve from the last "
                               "step's increment (false: the tangent predictor)")
    keep_out: list = _field([], points=3, doc="extra discs [[x, y, diameter], ...] (mm) that "
                            "the admissible region excludes (grown by clearance), e.g. the "
                            "objects of scenarios a run does not simulate, so that runs on "
                            "different scenarios evolve in one design region")


@dataclasses.dataclass
class ScenarioConfig:
    """One grasp scenario (a ``[[scenario]]`` table); the four of SPEC's table by default."""

    name: str = _field("f1", doc="objective name (unique)")
    object: str = _field("disc", choices=("disc", "polygon"), doc="object shape")
    object_x: float = _field(28.0, doc="object centre (mm)")
    object_y: float = _field(-18.0)
    diameter: float = _field(35.0, lo=0.0, lo_open=True, doc="disc: diameter (mm)")
    vertices: list = _field([], points=2, doc="polygon (rigid): outline [[x, y], ...] (mm) "
                            "relative to (object_x, object_y), without repeating the first")
    soft: bool = _field(False, doc="deformable object (true) or rigid")
    object_E: float = _field(0.5, lo=0.0, lo_open=True, doc="soft object's Young's modulus (MPa)")
    object_nu: float = _field(0.45, lo=0.0, hi=0.499, doc="soft object's Poisson's ratio")
    mu: float = _field(0.5, lo=0.0, doc="friction coefficient gripper-object")
    delta_x: float = _field(10.0, lo=0.0, doc="pull stroke of the base along -x (mm)")
    objective: str = _field("area", choices=("area", "energy_pull", "pull"),
                            doc="area: -int A dx; energy_pull: w max E_obj - int F dx; "
                                "pull: -int F dx")
    energy_weight: float = _field(50.0, lo=0.0, doc="w of the energy_pull objective "
                                  "(docs/scenes.md: why 50, not the paper's 500)")
    contact: bool = _field(True, doc="contact with the object and the symmetry wall")
    friction: bool = _field(True, doc="friction between gripper and object")
    inertia: bool = _field(False, doc="Newmark dynamics instead of quasi-static steps")
    self_contact: bool = _field(False, doc="the gripper's own boundary repels itself (ribs "
                                "folding onto each other; about 1.75x the time per Newton "
                                "iteration, docs/contact.md)")
    close_steps: int = _field(10, lo=1, doc="load steps of the closure")
    pull_steps: int = _field(10, lo=1, doc="load steps of the pull")
    step_levels: int = _field(0, lo=0, hi=12, doc="adaptive load stepping: a step is cut "
                              "into 2^step_levels substeps at most where contact starts, "
                              "slips or Newton fails (0: uniform steps)")
    step_rtol: float = _field(0.05, lo=0.0, lo_open=True, doc="adaptive stepping: largest "
                              "departure of reactions and contact force from their linear "
                              "extrapolation over a substep, relative to their largest value")
    step_rows: int = _field(4, lo=1, doc="adaptive stepping: substeps recorded per step at "
                            "most (beyond them the steps are not cut)")
    duration: float = _field(1.0, lo=0.0, lo_open=True, doc="simulated time (s; inertia only)")
    newton_iters: int = _field(50, lo=1, doc="Newton iteration budget per solve")
    friction_iterations: int = _field(3, lo=1, doc="friction: solves per load step at most, "
                                      "the lagged normal forces and tangents refreshed between "
                                      "(1: lagged from the last step)")
    friction_rtol: float = _field(1e-3, lo=0.0, doc="friction: relative change of the lagged "
                                  "normal forces that ends a step's solves")


def default_scenarios() -> list[ScenarioConfig]:
    """SPEC's four scenarios: large rigid, large soft, small soft, small rigid (the pin)."""
    return [
        ScenarioConfig("f1", object_x=28.0, diameter=35.0, soft=False, delta_x=10.0,
                       objective="area"),
        ScenarioConfig("f2", object_x=28.0, diameter=35.0, soft=True, delta_x=10.0,
                       objective="energy_pull"),
        ScenarioConfig("f3", object_x=37.0, diameter=10.0, soft=True, delta_x=16.0,
                       objective="energy_pull"),
        ScenarioConfig("f4", object_x=37.0, diameter=1.5, soft=False, delta_x=18.0,
                       objective="pull"),
    ]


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
    cpu_devices: int = _field(0, lo=0, doc="CPU devices the evaluation is split over (0: one "
                              "per core); the objectives do not depend on it")


@dataclasses.dataclass
class FidelityConfig:
    final_nelx: int = _field(0, lo=0, doc="elements along x of the mesh the front is simulated "
                             "again on (0: no second fidelity); the search runs on task.nelx")
    final_nely: int = _field(0, lo=0, doc="elements along y of that mesh (0 with final_nelx)")
    final_set: list = _field([], doc="further SECTION.KEY=VALUE settings of the fine "
                                  "evaluation of a grasp run (grasp.* and scenario.NAME.* "
                                  "keys), e.g. \"grasp.soft_radial=16\"")
    reevaluate_every: int = _field(0, lo=0, doc="generations between re-evaluations of the "
                                   "front (0: at the end only)")
    max_designs: int = _field(32, lo=1, doc="front designs simulated again each time at most "
                              "(the best per objective first)")

    @property
    def enabled(self) -> bool:
        return self.final_nelx > 0


@dataclasses.dataclass
class Config:
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    genotype: GenotypeConfig = dataclasses.field(default_factory=GenotypeConfig)
    algorithm: AlgorithmConfig = dataclasses.field(default_factory=AlgorithmConfig)
    descriptor: DescriptorConfig = dataclasses.field(default_factory=DescriptorConfig)
    budget: BudgetConfig = dataclasses.field(default_factory=BudgetConfig)
    run: RunConfig = dataclasses.field(default_factory=RunConfig)
    grasp: GraspConfig = dataclasses.field(default_factory=GraspConfig)
    scenario: list = dataclasses.field(default_factory=default_scenarios)
    fidelity: FidelityConfig = dataclasses.field(default_factory=FidelityConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """The resolved configuration as TOML (what the run folder stores)."""
        lines = []
        for section, values in self.to_dict().items():
            if section in _GRASP_ONLY and self.task.name != "grasp":
                continue
            tables = values if isinstance(values, list) else [values]
            for table in tables:
                lines.append(f"[[{section}]]" if isinstance(values, list) else f"[{section}]")
                lines += [f"{key} = {toml_value(v)}" for key, v in table.items()]
                lines.append("")
        return "\n".join(lines)


_GRASP_ONLY = ("grasp", "scenario")


def toml_value(v) -> str:
    """``v`` written as a TOML value (``true``, ``"text"``, ``[1, 2]``, ``0.5``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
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
    elif hint is list and meta.get("points"):
        def number(x):
            return isinstance(x, (int, float)) and not isinstance(x, bool)

        n = meta["points"]
        if not isinstance(value, list) or not all(
                isinstance(p, list) and len(p) == n and all(map(number, p)) for p in value):
            form = "[x, y] number pairs" if n == 2 else "[x, y, diameter] number triples"
            raise ConfigError(f"{where}: must be a list of {form}, got {value!r}")
        value = [[float(x) for x in p] for p in value]
        if n == 3 and any(p[2] <= 0 for p in value):
            raise ConfigError(f"{where}: every diameter must be > 0, got {value!r}")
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
        if name == "scenario":
            if not (isinstance(values, list) and values
                    and all(isinstance(v, dict) for v in values)):
                raise ConfigError("scenario: must be a list of [[scenario]] tables")
            built[name] = [_section(f"scenario[{i}]", ScenarioConfig, v)
                           for i, v in enumerate(values)]
            continue
        if not isinstance(values, dict):
            raise ConfigError(f"{name}: must be a section [{name}], got {values!r}")
        built[name] = _section(name, sections[name].default_factory, values)
    config = Config(**built)
    _check_cross(config)
    return config


def _section(where: str, cls, values: dict):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(fields)})")
        kwargs[key] = _check_value(f"{where}.{key}", fields[key], value, hints[key])
    return cls(**kwargs)


def _check_cross(config: Config) -> None:
    a = config.algorithm
    if a.k >= a.pop_size + a.n_offspring:
        raise ConfigError(f"algorithm.k: must be < pop_size + n_offspring, got {a.k}")
    if config.genotype.hooks and config.task.name != "grasp":
        raise ConfigError(f"genotype.hooks: applies to the grasp task only, got "
                          f"{config.genotype.hooks} with task.name = {config.task.name!r}")
    if config.task.name == "grasp":
        names = [s.name for s in config.scenario]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ConfigError(f"scenario[{i}].name: {name!r} is used twice")
        if a.gradient_steps:
            raise ConfigError("algorithm.gradient_steps: gradient-assisted variation is only "
                              "available for the structural tasks, got "
                              f"{a.gradient_steps} with task.name = 'grasp'")
        if config.task.cover_penal != TaskConfig.cover_penal:
            raise ConfigError("task.cover_penal: applies to the structural tasks only (the grasp "
                              "task's is grasp.cover_penal), got "
                              f"{config.task.cover_penal} with task.name = 'grasp'")
    fid = config.fidelity
    if (fid.final_nelx > 0) != (fid.final_nely > 0):
        raise ConfigError("fidelity.final_nely: set final_nelx and final_nely together (both 0: "
                          f"off), got {fid.final_nelx} and {fid.final_nely}")
    if not fid.enabled and (fid.final_set or fid.reevaluate_every):
        raise ConfigError("fidelity.final_nelx: final_set and reevaluate_every need a fine mesh "
                          "(final_nelx, final_nely)")
    if fid.enabled:
        fine_config(config)  # its settings are checked now, not at the first re-evaluation
    if config.descriptor.features:
        from pdns_jax.design.descriptors import REGISTRY

        unknown = [f for f in config.descriptor.features if f not in REGISTRY]
        if unknown:
            raise ConfigError(
                f"descriptor.features: unknown {unknown} (known: {', '.join(REGISTRY)})"
            )


# Settings a resume may change (the budget and the cadence of logs, checkpoints, progress and
# re-evaluations);
# every other setting defines the search and its state, and must stay as the run began.
RESUMABLE = ("budget.generations", "run.log_every", "run.checkpoint_every", "run.progress",
             "run.cpu_devices", "fidelity.reevaluate_every", "fidelity.max_designs")


def _flat(config: Config) -> dict[str, Any]:
    """``{"section.key": value}`` (``"scenario[i].key"`` for the scenario tables)."""
    flat = {}
    for section, values in config.to_dict().items():
        if isinstance(values, list):
            for i, table in enumerate(values):
                flat.update({f"{section}[{i}].{k}": v for k, v in table.items()})
        else:
            flat.update({f"{section}.{k}": v for k, v in values.items()})
    return flat


def resume_changes(stored: Config, requested: Config) -> list[tuple[str, Any, Any]]:
    """The settings that ``requested`` changes from the run's ``stored`` configuration, as
    ``(key, stored value, requested value)``; only :data:`RESUMABLE` keys may change
    (``run.out`` is where the run is, not a setting, and is ignored).

    Raises:
      ConfigError: one line naming the first forbidden change with both values.
    """
    old, new = _flat(stored), _flat(requested)
    if requested.task.name != "grasp":  # the grasp sections are not part of such a run
        old = {k: v for k, v in old.items() if not k.startswith(_GRASP_ONLY)}
        new = {k: v for k, v in new.items() if not k.startswith(_GRASP_ONLY)}
    missing = "(absent)"
    keys = [k for k in dict.fromkeys([*old, *new]) if k != "run.out"]
    changed = [(k, old.get(k, missing), new.get(k, missing)) for k in keys
               if old.get(k, missing) != new.get(k, missing)]
    forbidden = [c for c in changed if c[0] not in RESUMABLE]
    if forbidden:
        key, was, now = forbidden[0]
        more = f" (and {len(forbidden) - 1} more)" if len(forbidden) > 1 else ""
        raise ConfigError(
            f"--resume: {key} is {toml_value(was)} in the run and {toml_value(now)} now; "
            f"only {', '.join(RESUMABLE)} may change on resume{more}")
    return changed


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"section.key=value"`` → (``["section", "key"]``, value parsed as TOML, else a string);
    ``"scenario.NAME.key=value"`` → (``["scenario", "NAME", "key"]``, value)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected section.key=value")
    path, raw = text.split("=", 1)
    keys = path.strip().split(".")
    n_keys = 3 if keys[0] == "scenario" else 2
    if len(keys) != n_keys or not all(keys):
        form = "scenario.NAME.key" if n_keys == 3 else "section.key"
        raise ConfigError(f"--set {text}: the key must be {form}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return keys, value


def from_results_attrs(attrs: dict) -> Config:
    """The configuration a results file stores (its ``config`` attribute, TOML)."""
    return from_dict(tomllib.loads(str(attrs["config"])))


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
        keys, value = parse_override(text)
        if keys[0] == "scenario":
            _override_scenario(data, keys[1], keys[2], value)
            continue
        section, key = keys
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise ConfigError(f"--set {section}.{key}: {section} is not a section")
        data[section][key] = value
    return from_dict(data)


def fine_config(config: Config) -> Config:
    """The configuration of the fine evaluation: ``config`` on the mesh ``fidelity.final_nelx
    x final_nely`` with ``fidelity.final_set`` applied (the search's own settings unchanged).

    A grasp domain is in mm whatever its mesh. A structural task's domain is its mesh of unit
    elements, so its fine mesh must refine both axes by the same ratio ``r``, which scales the
    domain by ``r``; ``genotype.th_max`` (mm) is scaled by ``r`` too, so each design is the same
    shape relative to the domain (compliance of a plane structure does not change with its
    scale) and is only resolved ``r`` times finer.
    """
    fid = config.fidelity
    data = config.to_dict()
    data["fidelity"] = {}
    data["task"].update(nelx=fid.final_nelx, nely=fid.final_nely)
    t = config.task
    if t.name != "grasp":
        if fid.final_nelx * t.nely != fid.final_nely * t.nelx:
            raise ConfigError(f"fidelity.final_nely: a structural task's fine mesh refines both "
                              f"axes alike (final_nelx / nelx = final_nely / nely), got "
                              f"{fid.final_nelx} x {fid.final_nely} for {t.nelx} x {t.nely}")
        data["genotype"]["th_max"] = config.genotype.th_max * fid.final_nelx / t.nelx
    for text in fid.final_set:
        keys, value = parse_override(text)
        if t.name != "grasp" or keys[0] not in ("grasp", "scenario"):
            raise ConfigError(f"fidelity.final_set: {text!r} is not a setting of the fine "
                              "evaluation (grasp.* or scenario.NAME.* keys of a grasp run)")
        if keys[0] == "scenario":
            _override_scenario(data, keys[1], keys[2], value)
        else:
            data["grasp"][keys[1]] = value
    try:
        return from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"fidelity.final_set: {err}") from None


def _override_scenario(data: dict, name: str, key: str, value) -> None:
    """Apply ``--set scenario.NAME.key=value`` to the file's scenarios (or the defaults)."""
    if "scenario" not in data:
        data["scenario"] = [dataclasses.asdict(s) for s in default_scenarios()]
    tables = data["scenario"]
    if not isinstance(tables, list):
        raise ConfigError("scenario: must be a list of [[scenario]] tables")
    names = [t.get("name", ScenarioConfig.name) for t in tables if isinstance(t, dict)]
    if name not in names:
        raise ConfigError(f"--set scenario.{name}.{key}: no scenario named {name!r} "
                          f"(known: {', '.join(names)})")
    tables[names.index(name)][key] = value
