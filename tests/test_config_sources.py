"""One source for each default: a problem family's schema is its constructor's arguments with their
defaults; every other value lives in a YAML file, its schema giving only types and docs. Every
config of every command, with every option of every group, composes with no value missing, and
no other schema field carries a value of its own."""

import dataclasses
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import MISSING, OmegaConf

import marl_api
from marl_api.cli import bench_schema
from marl_api.config import backend_schema, schema, train_schema
from marl_api.cli.export import ExportConfig

CONFIGS = Path(marl_api.__file__).resolve().parent / "configs"


def options(group: str) -> list[str]:
    return sorted(path.stem for path in (CONFIGS / group).glob("*.yaml"))


COMPOSITIONS = (
    [("eval", [f"problem={p}"]) for p in options("problem")]
    + [("train", [f"problem={p}"]) for p in options("problem")]
    + [
        ("train", [f"{group}={option}"])
        for group in ("rollout", "eval", "policy", "value", "backend", "trainer")
        for option in options(group)
    ]
    + [("train", [f"+experiment={option}"]) for option in options("experiment")]
    + [("bench", []), ("bench", ["quick=true"]), ("export", ["checkpoint=run", "out=export"])]
)


def compose_config(name: str, overrides: list[str]):
    for module in (schema, train_schema, backend_schema, bench_schema):
        module.register()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


@pytest.mark.parametrize("name, overrides", COMPOSITIONS, ids=[" ".join([n, *o]) for n, o in COMPOSITIONS])
def test_every_config_composes_with_every_value_given_by_a_yaml_file(name, overrides):
    cfg = compose_config(name, overrides)
    assert OmegaConf.missing_keys(cfg) == set()


def schemas():
    found = {}
    for module in (schema, train_schema, backend_schema, bench_schema):
        for value in vars(module).values():
            if dataclasses.is_dataclass(value) and value.__module__ == module.__name__:
                found[value.__name__] = value
    found["ExportConfig"] = ExportConfig
    return found


@pytest.mark.parametrize("name", sorted(schemas()))
def test_no_schema_field_holds_a_value(name):
    """A field is MISSING (its value is in a YAML file) or a nested schema; a problem family's
    schema holds its constructor's defaults (tested below)."""
    cls = schemas()[name]
    if cls in schema.PROBLEM_SCHEMAS.values():
        return
    for f in dataclasses.fields(cls):
        nested = f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory)
        assert f.default == MISSING or nested, f"{name}.{f.name} = {f.default!r} in the schema"


@pytest.mark.parametrize("family", sorted(schema.PROBLEM_SCHEMAS))
def test_a_familys_schema_has_its_constructors_arguments_and_the_registrys_name(family):
    import inspect

    from marl_api.problems.registry import PROBLEMS

    node = OmegaConf.structured(schema.PROBLEM_SCHEMAS[family])
    assert node.name == family
    parameters = dict(inspect.signature(PROBLEMS[family].__init__).parameters)
    parameters.pop("self")
    assert set(node) - {"name"} == set(parameters), f"{family}: schema {sorted(node)}, constructor {sorted(parameters)}"
    for key, parameter in parameters.items():
        if parameter.default is inspect.Parameter.empty:
            assert OmegaConf.is_missing(node, key), f"{family}.{key}"
        else:
            given = OmegaConf.to_container(node)[key]
            expected = list(parameter.default) if isinstance(parameter.default, tuple) else parameter.default
            assert given == expected, f"{family}.{key}: schema {given!r}, constructor {parameter.default!r}"


def test_a_familys_schema_refuses_a_value_of_the_wrong_type_naming_it():
    """The derived schema keeps the annotation's type: a string for an int is refused on compose."""
    with pytest.raises(Exception, match="spiders"):
        compose_config("train", ["problem.spiders=many"])


def test_a_problem_preset_lists_only_the_values_it_changes():
    for path in sorted((CONFIGS / "problem").glob("*.yaml")):
        raw = OmegaConf.to_container(OmegaConf.load(path))
        family = raw.pop("defaults")[0].split("/")[-1].split("@")[0]
        defaults = OmegaConf.to_container(OmegaConf.structured(schema.PROBLEM_SCHEMAS[family]))
        same = [key for key, value in raw.items() if defaults.get(key, MISSING) == value]
        assert not same, f"{path.name} repeats the constructor's defaults of {same}"


def test_the_rollout_controllers_defaults_are_the_rollout_yamls():
    import inspect

    from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout
    from marl_api.rollout.base import RolloutController

    yaml = OmegaConf.to_container(OmegaConf.load(CONFIGS / "rollout" / "default.yaml"))
    for cls in (RolloutController, MultiagentRollout, AutonomousRollout, StandardRollout):
        for name, parameter in inspect.signature(cls.__init__).parameters.items():
            if name in yaml:
                assert parameter.default == yaml[name], (
                    f"{cls.__name__}({name}={parameter.default!r}), yaml {yaml[name]!r}"
                )


# What a preset may change: the sizes of an iteration and of its evaluation, the samples and
# truncations that set an iteration's cost, how often the rollouts are evaluated and the torch
# threads; no algorithm setting (loss, network inputs, significance rule, value fit).
SIZES = {
    "rollout.samples",
    "rollout.truncation",
    "eval.episodes",
    "eval.max_steps",
    "value.samples",
    "value.truncation",
    *(
        f"trainer.{key}"
        for key in (
            "iterations",
            "states",
            "trajectories",
            "horizon",
            "chunk",
            "improve_samples",
            "label_episodes",
            "policy_episodes",
            "rollout_every",
            "threads",
        )
    ),
}


def leaves(node, prefix=""):
    if not isinstance(node, dict):
        return {prefix[:-1]: node}
    return {k: v for key, value in node.items() for k, v in leaves(value, f"{prefix}{key}.").items()}


@pytest.mark.parametrize("option", options("experiment"))
def test_an_experiment_preset_changes_only_sizes(option):
    preset = compose_config("train", [f"+experiment={option}"])
    plain = compose_config("train", [f"problem={preset.problem.name}"])
    changed = {
        key
        for key, value in leaves(OmegaConf.to_container(preset)).items()
        if not key.startswith("problem.") and OmegaConf.select(plain, key) != value
    }
    assert changed and changed <= SIZES, changed - SIZES
