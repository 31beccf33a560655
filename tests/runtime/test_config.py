import tomllib
from pathlib import Path

import pytest

from pdns_jax.runtime.config import Config, ConfigError, from_dict, load

CONFIGS = sorted((Path(__file__).parents[2] / "configs").glob("*.toml"))


def write(tmp_path, text):
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_defaults_and_round_trip(tmp_path):
    config = from_dict({})
    assert config == Config()
    again = load(write(tmp_path, config.to_toml()))
    assert again == config


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_configs_are_valid(path):
    config = load(path)
    expected = "grasp" if path.stem.startswith("grasp") else path.stem
    assert config.task.name == {"demo": "mbb"}.get(path.stem, expected)
    again = from_dict(tomllib.loads(config.to_toml()))
    assert again == config


def test_there_is_a_config_per_task_and_grasp_run():
    names = {p.stem for p in CONFIGS}
    assert names >= {"mbb", "inverter", "gripper", "demo", "grasp_4obj", "grasp_small"}
    assert {f"grasp_1obj_f{i}" for i in range(1, 5)} <= names
    assert {f"grasp_2obj_f4_f{i}" for i in range(1, 4)} <= names
    by_run = {n: [s.name for s in load(p).scenario] for n, p in
              ((p.stem, p) for p in CONFIGS if p.stem.startswith("grasp"))}
    assert by_run["grasp_4obj"] == ["f1", "f2", "f3", "f4"]
    assert by_run["grasp_2obj_f4_f2"] == ["f4", "f2"] and by_run["grasp_1obj_f3"] == ["f3"]


@pytest.mark.parametrize(
    "text, message",
    [
        ("[task]\nnam = 'mbb'", "task.nam: unknown key"),
        ("[tasks]\nname = 'mbb'", "tasks: unknown section"),
        ("[task]\nname = 'bridge'", "task.name: must be one of"),
        ("[budget]\ngenerations = 0", "budget.generations: must be >= 1"),
        ("[budget]\ngenerations = 2.5", "budget.generations: must be an integer"),
        ("[genotype]\nd_max = 1.5", "genotype.d_max: must be <= 1.0"),
        ("[genotype]\nd_max = 0", "genotype.d_max: must be > 0.0"),
        ("[task]\ncover_penal = 0.5", "task.cover_penal: must be >= 1.0"),
        ("[task]\ncover_penal = 5.5", "task.cover_penal: must be <= 5.0"),
        ("[task]\nname = 'grasp'\ncover_penal = 1.0", "task.cover_penal: applies to the "
         "structural tasks only"),
        ("[grasp]\ncover_penal = 0.9", "grasp.cover_penal: must be >= 1.0"),
        ("[run]\nprogress = 1", "run.progress: must be true or false"),
        ("[descriptor]\nfeatures = ['spread', 'nope']", "descriptor.features: unknown"),
        ("task = 3", "task: must be a section"),
        ("[task\n", "not valid TOML"),
    ],
)
def test_bad_configs_name_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        load(write(tmp_path, text))


def test_overrides(tmp_path):
    path = write(tmp_path, "[task]\nname = 'mbb'\n")
    config = load(path, ["budget.generations=7", "task.name=inverter", "run.out=x/y"])
    assert config.budget.generations == 7 and config.task.name == "inverter"
    assert config.run.out == "x/y"
    with pytest.raises(ConfigError, match="budget.generation: unknown key"):
        load(path, ["budget.generation=7"])
    with pytest.raises(ConfigError, match="section.key=value"):
        load(path, ["budget.generations"])


def test_missing_file():
    with pytest.raises(ConfigError, match="not found"):
        load("/nonexistent/config.toml")
