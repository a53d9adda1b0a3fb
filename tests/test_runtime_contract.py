"""Contract violations at run time are clear errors naming what broke them: controls outside
U^l(x) from a policy, a base policy or a rollout, empty control sets, `step` results of the
wrong shape or dtype, non-finite costs and terminal costs, and bad evaluation inputs."""

import pytest
import torch

from marl_api.evaluation import evaluate
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import AutonomousRollout, MultiagentRollout
from marl_api.training.sample import sample_states


def line(**methods):
    cls = type("Line", (SpidersAndFlies,), methods)
    return cls(size=8, spiders=2, flies=2, fly_motion="stationary")


def no_right_for_agent_0(self, x):
    mask = SpidersAndFlies.control_mask(self, x).clone()
    mask[..., 0, 1] = False
    return mask


def always_right(x):
    return torch.ones(*x.shape[:-1], 2, dtype=torch.long)


def states(problem, n=8):
    return problem.initial_states(n, torch.Generator().manual_seed(0))


def test_a_policy_control_outside_its_set_names_the_controller_agent_and_state():
    problem = line(control_mask=no_right_for_agent_0)
    with pytest.raises(ValueError, match=r"controller 'greedy' chose control 1 for agent 0, which is not in U\^0\(x\)"):
        evaluate(problem, {"greedy": always_right}, states(problem), max_steps=5)


def test_a_policy_returning_one_row_is_refused():
    problem = line()
    with pytest.raises(ValueError, match=r"controller 'row' must return controls long\[8, 2\] for 8 states"):
        evaluate(problem, {"row": lambda x: torch.zeros(2, dtype=torch.long)}, states(problem), max_steps=5)


@pytest.mark.parametrize(
    "make",
    [
        lambda p, b: MultiagentRollout(p, b, samples=1, truncation=3),
        lambda p, b: AutonomousRollout(p, b, samples=1, truncation=3),
    ],
)
def test_a_base_policy_outside_its_set_is_refused_inside_a_rollout(make):
    problem = line(control_mask=no_right_for_agent_0)
    with pytest.raises(ValueError, match=r"the base policy chose control 1 for agent 0"):
        make(problem, always_right)(states(problem), torch.Generator().manual_seed(0))


def test_the_sampler_refuses_a_base_policy_outside_its_set():
    problem = line(control_mask=no_right_for_agent_0)
    with pytest.raises(ValueError, match=r"the base policy mu\^k chose control 1 for agent 0"):
        sample_states(problem, always_right, 10, 4, 5, 0.0, torch.Generator().manual_seed(0))


def test_an_empty_control_set_is_an_error_naming_the_agent():
    def empty_for_agent_1(self, x):
        mask = SpidersAndFlies.control_mask(self, x).clone()
        mask[..., 1, :] = False
        return mask

    problem = line(control_mask=empty_for_agent_1)
    rollout = MultiagentRollout(problem, problem.base_policy(), samples=1, truncation=2)
    with pytest.raises(ValueError, match=r"control_mask: agent 1 has no allowed control at the non-terminal state"):
        rollout(states(problem), torch.Generator().manual_seed(0))


def test_a_step_of_the_wrong_dtype_is_an_error_naming_step():
    problem = line(
        step=lambda self, x, u, w: (
            SpidersAndFlies.step(self, x, u, w)[0].float(),
            SpidersAndFlies.step(self, x, u, w)[1],
        )
    )
    with pytest.raises(ValueError, match=r"step must return next states torch.int16\[8, 4\], got torch.float32"):
        evaluate(problem, {"base": problem.base_policy()}, states(problem), max_steps=5)
    rollout = MultiagentRollout(problem, problem.base_policy(), samples=1, truncation=2)
    with pytest.raises(ValueError, match=r"step must return next states"):
        rollout(states(problem), torch.Generator().manual_seed(0))


def test_a_nan_cost_and_a_nan_terminal_cost_are_errors():
    problem = line(
        step=lambda self, x, u, w: (
            SpidersAndFlies.step(self, x, u, w)[0],
            SpidersAndFlies.step(self, x, u, w)[1] * float("nan"),
        )
    )
    with pytest.raises(ValueError, match=r"step returned the cost nan at the state"):
        evaluate(problem, {"base": problem.base_policy()}, states(problem), max_steps=5)
    good = line()
    rollout = MultiagentRollout(
        good,
        good.base_policy(),
        samples=1,
        truncation=0,
        terminal_cost=lambda x: torch.full(x.shape[:-1], float("nan")),
    )
    with pytest.raises(ValueError, match=r"terminal_cost returned nan at the state"):
        rollout(states(good), torch.Generator().manual_seed(0))


def test_the_shipped_step_refuses_controls_outside_the_range():
    problem = SpidersAndFlies(size=(4, 4), spiders=2, flies=2)
    x = states(problem, 3)
    w = problem.sample_disturbance((3,), torch.Generator().manual_seed(1))
    with pytest.raises(ValueError, match=r"step: a control must lie in \[0, 5\), got -1"):
        problem.step(x, torch.tensor([[0, -1]] * 3), w)
    with pytest.raises(ValueError, match=r"step: controls must be long\[3, 2\]"):
        problem.step(x, torch.tensor([0, 1]), w)


def test_evaluate_converts_integer_states_and_refuses_float_or_empty_ones():
    problem = line()
    x = states(problem)
    base = {"base": problem.base_policy()}
    same = evaluate(problem, base, x, max_steps=20)["base"].costs
    assert torch.equal(evaluate(problem, base, x.long(), max_steps=20)["base"].costs, same)
    with pytest.raises(ValueError, match=r"initial_states must hold torch.int16 states .* got torch.float32"):
        evaluate(problem, base, x.float(), max_steps=20)
    with pytest.raises(ValueError, match=r"initial_states is empty"):
        evaluate(problem, base, x[:0], max_steps=20)
    with pytest.raises(ValueError, match=r"initial_states must have the shape \[N, \*\(4,\)\]"):
        evaluate(problem, base, x[0], max_steps=20)
