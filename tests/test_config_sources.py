"""One source for each default: the YAML files hold every value, the schema dataclasses only types
and docs. Every config of every command, with every option of every group, composes with no value
missing, and no schema field carries a value of its own."""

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
    """A field is MISSING (its value is in a YAML file), a nested schema, or a problem family's name
    (which says which schema a problem config is checked against)."""
    cls = schemas()[name]
    for f in dataclasses.fields(cls):
        nested = f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory)
        family = f.name == "name" and issubclass(cls, schema.ProblemConfig) and cls is not schema.ProblemConfig
        assert f.default == MISSING or nested or family, f"{name}.{f.name} = {f.default!r} in the schema"


@pytest.mark.parametrize("family", sorted(schema.PROBLEM_SCHEMAS))
def test_a_familys_schema_has_its_constructors_arguments_and_the_registrys_name(family):
    import inspect

    from marl_api.problems.registry import PROBLEMS

    fields = {field.name for field in dataclasses.fields(schema.PROBLEM_SCHEMAS[family])} - {"name"}
    arguments = set(inspect.signature(PROBLEMS[family].__init__).parameters) - {"self"}
    assert fields == arguments, f"{family}: schema {sorted(fields)}, constructor {sorted(arguments)}"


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
