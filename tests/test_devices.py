"""The `device` setting on a machine without a GPU: names are checked before any work, a problem
moves with its tables, checkpoints hold CPU tensors, and every layer creates its tensors on the
device of its inputs.

The last is checked without a GPU: with torch's default device set to `meta`, a tensor made
without `device=` lands on `meta`, where an operation with a CPU tensor fails or gives garbage;
so a run on CPU states under that default that gives the same numbers as the plain run shows
that nothing was made on the default device (on a GPU it would have been made on the CPU).
"""

import contextlib
from types import SimpleNamespace

import pytest
import torch

import marl_api
from marl_api import devices
from marl_api.evaluation import evaluate
from marl_api.exact import optimal_policy
from marl_api.policies import RandomControls
from marl_api.policies.networks import NetworkPolicy, PolicyNetwork, TerminalCost, ValueNetwork, policy_features
from marl_api.problems import Pursuit, Repair, SpidersAndFlies, TeamGame
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout
from marl_api.rollout.qfactors import q_factors
from marl_api.training.sample import cost_unit, sample_states
from marl_api.training.value import cost_to_go
from marl_api.rollout.qfactors import Work
from marl_api.validation import ConfigError

NO_GPU = not torch.cuda.is_available()


@contextlib.contextmanager
def default_device(name: str):
    before = torch.get_default_device()
    torch.set_default_device(name)
    try:
        yield
    finally:
        torch.set_default_device(before)


def problems():
    """One problem of every shipped family, and the held-out couriers problem."""
    from couriers import Couriers

    return {
        "grid": SpidersAndFlies(size=(5, 5), spiders=2, flies=3),
        "evasive line": SpidersAndFlies(size=8, spiders=2, flies=2, fly_motion="evasive"),
        "stationary": SpidersAndFlies(size=(4, 4), spiders=2, flies=2, fly_motion="stationary", stage_cost="moves"),
        "team game": TeamGame([[1.0, 2.0], [3.0, 0.0]]),
        "repair": Repair(layout=(2, 2), robots=2, levels=2, deterioration=0.3, discount=0.9),
        "pursuit": Pursuit(x_size=6, y_size=6, n_evaders=2, n_pursuers=3, max_cycles=20),
        "couriers": Couriers(size=4, couriers=2, packages=2),
    }


def networks(problem, view: str, heuristic_input: bool):
    from marl_api.policies.entities import entity_layout

    torch.manual_seed(0)
    width = None
    nearest = 1 if view == "entities" else None  # fewer rows than entities: the nearest ones' sort and gather
    if view == "entities":
        n, width = entity_layout(problem, nearest)
        features = n * width
    else:
        features = problem.num_agent_features if view == "agent" else problem.num_features
    policy = PolicyNetwork(
        features,
        problem.num_agents,
        problem.num_controls,
        [16, 16],
        view=view,
        heuristic_input=heuristic_input,
        entity_width=width,
        nearest=nearest,
    )
    return policy, ValueNetwork(problem.num_features, [16])


def everything(problem, policy_net, value_net) -> list:
    """The numbers of every layer on `problem`: simulation, features, networks, Q-factors, the
    rollouts, the evaluation and the trainer's phases; each a tensor or a float."""
    generator = torch.Generator().manual_seed(3)
    x = problem.sample_initial(6, generator)
    heuristic = problem.base_policy()
    u = heuristic(x)
    w = problem.sample_disturbance((len(x),), generator)
    y, g = problem.step(x, u, w)
    out = [x, u, w, y, g, problem.control_mask(x), problem.is_terminal(y), problem.features(x)]
    out.append(problem.agent_features(x))
    policy = NetworkPolicy(problem, policy_net)
    out += [policy_features(problem, x, **policy_net.inputs), policy(x)]
    terminal = TerminalCost(problem, value_net)
    out.append(terminal(x))
    settings = {"samples": 3, "truncation": 3, "terminal_cost": terminal}
    candidates = torch.stack([u, policy(x)], dim=1)
    q = q_factors(
        problem,
        x,
        candidates,
        heuristic,
        seed=5,
        reference=torch.zeros(len(x), dtype=torch.long, device=x.device),
        **settings,
    )
    out += [q.mean, q.stderr, q.diff_stderr]
    controllers = {
        "base": heuristic,
        "policy": policy,
        "random": RandomControls(problem, 1),
        "base_multiagent": MultiagentRollout(problem, heuristic, significance=1.0, **settings),
        "ordered": MultiagentRollout(problem, policy, order="optimized", **settings),
        "autonomous": AutonomousRollout(problem, heuristic, policy, **settings),
    }
    if problem.num_controls**problem.num_agents <= 64:
        controllers["standard"] = StandardRollout(problem, heuristic, **settings)
    report = evaluate(problem, controllers, x, max_steps=8, seed=2)
    untruncated = (
        q_factors(problem, x, candidates, heuristic, samples=2, max_steps=40) if problem.discount == 1 else None
    )
    out += [] if untruncated is None else [untruncated.mean]
    out += [r.costs for r in report.values()]
    states = sample_states(problem, heuristic, 40, 8, 5, 0.2, torch.Generator().manual_seed(4))
    out += [states, cost_unit(problem, heuristic, states, torch.Generator().manual_seed(5))]
    value = SimpleNamespace(samples=2, truncation=10)
    targets = cost_to_go(problem, heuristic, states, value, torch.Generator().manual_seed(6), 1 << 16, Work(), chunk=16)
    out.append(targets)
    entities = problem.entities(x)
    if entities is not None:
        out += list(entities)
    return out


def same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return a.device == b.device and a.dtype == b.dtype and torch.equal(a.nan_to_num(), b.nan_to_num())
    return a == b


def test_device_names_are_checked_before_any_work():
    assert devices.resolve("cpu") == torch.device("cpu")
    assert devices.resolve(None) == devices.resolve("auto")
    if NO_GPU:
        assert devices.resolve("auto") == torch.device("cpu")
        for name in ("cuda", "cuda:0", "cuda:3"):
            with pytest.raises(ValueError, match=f"device='{name}', but torch sees no GPU"):
                devices.resolve(name)
    for bad in ("tpu", "gpu", "cuda:x", 3):
        with pytest.raises(ValueError, match="device must be one of auto, cpu, cuda or cuda:N, got"):
            devices.resolve(bad)


@pytest.mark.skipif(not NO_GPU, reason="a machine with a GPU runs tests/test_gpu.py")
def test_a_gpu_that_is_not_there_is_refused_by_every_entry_point(tmp_path):
    from marl_api.cli.eval import validate as validate_eval
    from marl_api.training.setup import compose_training, validate as validate_train
    from hydra import compose, initialize_config_dir
    from marl_api.training.setup import CONFIG_DIR

    with pytest.raises(ConfigError, match="device: device='cuda', but torch sees no GPU"):
        validate_train(compose_training("train", ["device=cuda"]))
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=["device=cuda:1"])
    with pytest.raises(ConfigError, match="device: device='cuda:1'"):
        validate_eval(cfg)
    with pytest.raises(ConfigError, match="device: device='cuda'"):
        marl_api.train(SpidersAndFlies(size=5, spiders=1, flies=1), tmp_path / "run", device="cuda")
    assert not (tmp_path / "run").exists()
    from marl_api.cli import bench, bench_schema

    bench_schema.register()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="bench", overrides=["device=cuda", f"output={tmp_path / 'B.md'}"])
    with pytest.raises(ConfigError, match="device: device='cuda'"):
        bench.run(cfg, "marl-bench device=cuda", say=lambda *_: None)
    assert not (tmp_path / "B.md").exists()


def test_a_problem_moves_with_its_tables_and_keeps_its_cpu_copy():
    problem = SpidersAndFlies(size=(5, 5), spiders=2, flies=3)
    assert problem.to("cpu") is problem and problem.host is problem
    moved = problem.to("meta")
    assert moved is not problem and moved.device == torch.device("meta") and moved.host is problem
    assert moved.spider_moves.device == torch.device("meta") and problem.spider_moves.device == torch.device("cpu")
    assert moved.to("cpu") is problem
    states = moved.sample_initial(4, torch.Generator().manual_seed(0))
    assert states.device == torch.device("meta") and states.shape == (4, 5)


@pytest.mark.parametrize("name", list(problems()))
def test_every_layer_makes_its_tensors_on_the_device_of_its_inputs(name):
    problem = problems()[name]
    view = "entities" if problem.entities(problem.sample_initial(1)) is not None else "agent"
    policy_net, value_net = networks(problem, view, heuristic_input=True)
    plain = everything(problem, policy_net, value_net)
    problem = problems()[name]  # fresh scratch buffers
    with default_device("meta"):
        under_meta = everything(problem, policy_net, value_net)
    assert len(plain) == len(under_meta)
    for i, (a, b) in enumerate(zip(plain, under_meta)):
        assert same(a, b), f"result {i} differs under the meta default device"


def test_exact_dp_runs_on_the_cpu_copy():
    problem = SpidersAndFlies(size=5, spiders=2, flies=2, spider_start=[0, 4], fly_start=[1, 3])
    x = problem.sample_initial(1)
    plain = optimal_policy(problem, x)(x)
    with default_device("meta"):
        assert torch.equal(optimal_policy(problem, x)(x), plain)


def test_a_training_run_under_the_meta_default_gives_the_plain_run(tmp_path):
    """The trainer's phases, its evaluation, the checkpoint and the catalogue loaded from it make
    nothing on the default device: the same metrics bit for bit."""
    sizes = [
        "trainer=smoke",
        "trainer.iterations=1",
        "trainer.states=300",
        "trainer.trajectories=40",
        "trainer.policy_episodes=60",
        "trainer.label_episodes=20",
        "trainer.revisit=0.25",
        "eval.episodes=20",
        "trainer.gif=false",
        "progress=false",
    ]
    problem = SpidersAndFlies(size=6, spiders=2, flies=2)
    plain = marl_api.train(problem, tmp_path / "plain", sizes, say=lambda *_: None, device="cpu")
    with default_device("meta"):
        under_meta = marl_api.train(problem, tmp_path / "meta", sizes, say=lambda *_: None, device="cpu")
        catalogue = marl_api.load(tmp_path / "meta", device="cpu")
        x = catalogue.problem.sample_initial(8, torch.Generator().manual_seed(0))
        controls = catalogue.policy(x)

    def timeless(entry):
        if isinstance(entry, dict):
            return {k: timeless(v) for k, v in entry.items() if k not in ("time", "ms_per_decision")}
        if isinstance(entry, list):
            return [timeless(v) for v in entry]
        return entry

    assert timeless(plain) == timeless(under_meta)
    assert torch.equal(controls, marl_api.load(tmp_path / "plain", device="cpu").policy(x))
    saved = torch.load(sorted((tmp_path / "meta").glob("*.pt"))[-1], weights_only=True)
    tensors = [t for t in _tensors(saved)]
    assert tensors and all(t.device == torch.device("cpu") for t in tensors)


def _tensors(value):
    if isinstance(value, torch.Tensor):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _tensors(item)
    elif isinstance(value, (list, tuple)):
        for item in value:
            yield from _tensors(item)


def test_memory_check_is_silent_on_the_cpu():
    devices.memory_check(torch.device("cpu"), "anything", 1 << 60, "max_batch")


@pytest.mark.parametrize("name", list(problems()))
def test_every_shipped_problem_runs_where_its_states_are(name):
    marl_api.check_devices(problems()[name])


def test_the_guides_problem_runs_where_its_states_are():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "extending.md").read_text()
    namespace = {}
    exec(compile(text.split("```python\n", 1)[1].split("```", 1)[0], "pickers.py", "exec"), namespace)
    marl_api.check_devices(namespace["Pickers"]())


class Careless(TeamGame):
    """A control mask made on torch's default device, and a step whose cost table is made there."""

    def control_mask(self, x):
        return torch.ones(*x.shape[:-1], self.num_agents, self.num_controls, dtype=torch.bool)

    def step(self, x, u, w):
        y, g = super().step(x, u, w)
        return y, g + torch.zeros(len(x))


def test_a_method_that_makes_tensors_on_the_default_device_is_named():
    from marl_api.problems.check import ContractError

    with pytest.raises(ContractError) as error:
        marl_api.check_devices(Careless([[1.0, 2.0], [3.0, 0.0]]))
    failures = error.value.failures
    assert [f.split(":")[0] for f in failures] == ["control_mask", "step"]
    assert all("device=x.device" in f for f in failures)


def test_work_that_runs_on_the_cpu_refuses_a_gpu_and_takes_the_cpu_for_auto(tmp_path):
    from hydra import compose, initialize_config_dir

    from marl_api.cli.eval import eval_device, validate as validate_eval
    from marl_api.training.setup import CONFIG_DIR, compose_training, run_device, validate as validate_train

    with pytest.raises(ConfigError, match="the Ray workers run on the CPU; use device=cpu"):
        validate_train(compose_training("train", ["backend=ray", "device=cuda"]))
    assert run_device(compose_training("train", ["backend=ray", "device=auto"])) == torch.device("cpu")
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        exported = compose(config_name="eval", overrides=[f"export={tmp_path}", "controllers=[base]", "device=cuda"])
        zoo = compose(config_name="eval", overrides=["problem=pursuit", "env=pettingzoo", "device=auto"])
    with pytest.raises(ConfigError, match="an export's programs run on the CPU; use device=cpu"):
        validate_eval(exported)
    assert eval_device(zoo) == torch.device("cpu")
