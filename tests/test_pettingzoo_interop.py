"""Controllers acting in the real PettingZoo environment, `marl-eval env=pettingzoo`, the generic
`ParallelEnv` adapter and the throughput measurement."""

import json

import pytest
import torch

pytest.importorskip(
    "pettingzoo.sisl", reason="PettingZoo's SISL environments are not installed (pip install 'marl_api[pettingzoo]')"
)

from marl_api.cli import eval as eval_cli  # noqa: E402
from marl_api.config.validate import ConfigError  # noqa: E402
from marl_api.pettingzoo import bridge  # noqa: E402
from marl_api.pettingzoo.adapter import ParallelEnvProblem  # noqa: E402
from marl_api.pettingzoo.evaluate import evaluate_in_env, pettingzoo_seeds  # noqa: E402
from marl_api.pettingzoo.throughput import pursuit_throughput  # noqa: E402
from marl_api.policies import RandomControls  # noqa: E402
from marl_api.problems import Pursuit  # noqa: E402
from marl_api.rollout import AutonomousRollout, MultiagentRollout  # noqa: E402
from test_cli_eval import compose_eval  # noqa: E402

SMALL = {"x_size": 8, "y_size": 8, "n_evaders": 3, "n_pursuers": 4, "max_cycles": 25}


def test_episodes_in_pettingzoo_are_paired_and_pay_pettingzoos_reward():
    problem = Pursuit(**SMALL)
    base = problem.base_policy()
    controllers = {
        "random": RandomControls(problem, 0),
        "base": base,
        "multiagent": MultiagentRollout(problem, base, samples=2, truncation=3),
        "autonomous": AutonomousRollout(problem, base, samples=2, truncation=3),
    }
    report = evaluate_in_env(problem, controllers, episodes=3, seed=4, max_steps=25)
    assert list(report) == list(controllers) and report.seeds == pettingzoo_seeds(3, 4)
    for r in report.values():
        assert r.reward.shape == r.caught.shape == r.steps.shape == (3,)
        assert ((0 <= r.caught) & (r.caught <= 3)).all() and ((1 <= r.steps) & (r.steps <= 25)).all()
    assert report["base"].paired_diff["reward"].mean == 0
    assert report["multiagent"].q_factors_per_decision == 4 * (5 - 1) + 1  # the current controls carry over
    # the base policy's first episode replayed by hand: PettingZoo's reward, and minus the model's cost
    env = bridge.make_env(problem, seed=report.seeds[0])
    x, reward, cost = bridge.read_state(env, problem), 0.0, 0.0
    while env.agents:
        u = base(x)
        x, g = problem.step(x, u, bridge.evader_draws(env, problem))
        rewards = env.step(dict(zip(env.possible_agents, u.tolist())))[1]
        reward += sum(rewards.values()) / len(rewards)
        cost += g.item()
    assert report["base"].reward[0].item() == reward and reward == pytest.approx(-cost, abs=1e-9)
    assert report["base"].steps[0].item() == x[-1].item()
    table = report.table()
    assert "multiagent" in table and "vs base" in table
    head, _, *rows = table.splitlines()
    width = max(12, *(len(name) for name in controllers))  # the name column: every row alike
    assert all(row[:width].rstrip() == name and row[width] == " " for row, name in zip(rows, controllers))
    assert len({len(row) for row in rows}) == 1 and len(rows[0]) == len(head)


def test_marl_eval_env_pettingzoo_writes_the_report(tmp_path):
    cfg = compose_eval(
        "problem=pursuit",
        *[f"problem.{k}={v}" for k, v in SMALL.items()],
        "env=pettingzoo",
        "controllers=[random,base,base_multiagent,autonomous_base]",
        "eval.episodes=2",
        "eval.max_steps=25",
        "rollout.samples=2",
        "rollout.truncation=2",
    )
    report = eval_cli.run(cfg, tmp_path)
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written["env"] == "pettingzoo" and written["episodes"] == 2
    assert set(written["controllers"]) == {"random", "base", "base_multiagent", "autonomous_base"}
    assert written["controllers"]["base"]["reward"]["mean"] == pytest.approx(float(report["base"].reward.mean()))
    assert written["problem"]["x_size"] == 8


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["env=gym"], "env must be one of"),
        (["env=pettingzoo", "problem=spiders_flies_grid"], "problem=pursuit"),
        (["env=pettingzoo", "problem=pursuit", "controllers=[base,optimal]"], "optimal"),
    ],
)
def test_env_values_that_cannot_work_are_refused(overrides, key):
    with pytest.raises(ConfigError, match=key):
        eval_cli.prepare(compose_eval(*overrides))


def adapter_for(model):
    """The adapter's documented example: pursuit through the state bridge."""

    def save(env):
        return bridge.read_state(env, model)

    def restore(env, state, seed):
        if not env.agents:
            env.reset()
        bridge.write_state(env, model, state)
        bridge.pursuit_of(env)._seed(seed)

    base = model.base_policy()
    return ParallelEnvProblem(bridge.make_env(model), save, restore, lambda x: base(x[..., :-1]))


def test_the_adapter_steps_copies_as_the_model_does():
    model = Pursuit(**{**SMALL, "max_cycles": 4})
    problem = adapter_for(model)
    assert (problem.num_agents, problem.num_controls, problem.state_shape) == (4, 5, (model.state_shape[0] + 1,))
    g = torch.Generator().manual_seed(0)
    x = problem.initial_states(4, g)
    for _ in range(5):
        u = torch.randint(5, (4, 4), generator=g)
        w = problem.sample_disturbance((4,), g)
        y, cost = problem.step(x, u, w)
        for i in range(4):
            if problem.is_terminal(x[i]):
                assert torch.equal(y[i], x[i]) and cost[i] == 0
                continue
            env = bridge.make_env(model)
            bridge.write_state(env, model, x[i, :-1])
            bridge.pursuit_of(env)._seed(int(w[i]))
            expected, g_model = model.step(x[i, :-1], u[i], bridge.evader_draws(env, model))
            assert torch.equal(y[i, :-1], expected) and cost[i].item() == pytest.approx(g_model.item(), abs=1e-12)
            assert bool(y[i, -1]) == bool(model.is_terminal(expected))
        x = y
    assert problem.is_terminal(x).all()  # max_cycles = 4


def test_rollout_through_the_adapter_decides_as_on_the_model_when_evaders_are_frozen():
    model = Pursuit(**{**SMALL, "freeze_evaders": True, "max_cycles": 8})
    problem = adapter_for(model)
    x = problem.initial_states(2, torch.Generator().manual_seed(1))
    on_adapter = MultiagentRollout(problem, problem.base_policy(), samples=1, truncation=2)
    on_model = MultiagentRollout(model, model.base_policy(), samples=1, truncation=2)
    generator = torch.Generator().manual_seed(0)
    assert torch.equal(on_adapter(x, generator), on_model(x[:, :-1], torch.Generator().manual_seed(0)))


def test_the_adapter_refuses_what_it_cannot_wrap():
    model = Pursuit(**SMALL)
    env = bridge.make_env(model)
    with pytest.raises(TypeError, match="save"):
        ParallelEnvProblem(env, None, lambda *a: None, lambda x: x)
    with pytest.raises(ValueError, match="1-D tensor"):
        ParallelEnvProblem(env, lambda e: [1, 2], lambda *a: None, lambda x: x)


def test_throughput_reports_both_rates():
    t = pursuit_throughput(Pursuit(**SMALL), batch=64, model_steps=3, env_steps=5)
    assert t.model_agent_steps_per_s > 0 and t.pettingzoo_agent_steps_per_s > 0 and t.ratio > 0
