"""The policy networks (Section IV-D) and the agents' views they read: batched per-agent MLPs equal
the per-agent computation, each agent's logits come from its own view, and the spiders' egocentric
view holds what its docstring says."""

import pytest
import torch
from torch import nn

from marl_api.policies.networks import BLOCK, AgentMLPs, NetworkPolicy, PolicyNetwork, policy_features
from marl_api.problems import Repair, SpidersAndFlies


def grid():
    return SpidersAndFlies(size=(10, 10), spiders=3, flies=6, fly_motion="random")


def test_batched_agent_mlps_equal_one_mlp_an_agent():
    torch.manual_seed(0)
    nets = AgentMLPs(3, 7, [16, 8], 5)
    x = torch.randn(40, 3, 7)
    out = nets(x)
    for agent in range(3):
        layers = []
        for i, (w, b) in enumerate(zip(nets.weights, nets.biases)):
            linear = nn.Linear(w.shape[1], w.shape[2])
            linear.weight.data, linear.bias.data = w[agent].T.clone(), b[agent, 0].clone()
            layers += [linear] + ([nn.ReLU()] if i < 2 else [])
        expected = nn.Sequential(*layers)(x[:, agent])
        torch.testing.assert_close(out[:, agent], expected)
        torch.testing.assert_close(nets.one(x[:, agent], agent), expected)


def test_separate_agent_mlps_give_the_same_logits_on_one_thread_or_two():
    """An exported agent runs in the deploying process, whose torch threads are its own."""
    torch.manual_seed(3)
    nets = AgentMLPs(3, 36, [64, 64], 5)
    x = torch.randn(37, 3, 36)
    threads, out = torch.get_num_threads(), {}
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            with torch.no_grad():
                out[n] = (nets(x), [nets.one(x[:, agent], agent) for agent in range(3)])
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(out[1][0], out[2][0])
    assert all(torch.equal(a, b) for a, b in zip(out[1][1], out[2][1]))


@pytest.mark.parametrize("sharing", ["separate", "shared"])
@pytest.mark.parametrize("reformulated", [False, True])
def test_each_agents_logits_come_from_its_own_input(sharing, reformulated):
    torch.manual_seed(1)
    net = PolicyNetwork(9, 3, 4, [12], sharing=sharing, reformulated=reformulated)
    features = torch.randn(25, 3, 9)
    previous = torch.randint(4, (25, 3))
    logits = net(features, previous)
    for agent in range(3):
        torch.testing.assert_close(net.agent_logits(features[:, agent], agent, previous), logits[:, agent])
        changed = features.clone()
        changed[:, (agent + 1) % 3] += 1.0  # another agent's view
        torch.testing.assert_close(net(changed, previous)[:, agent], logits[:, agent])
    if reformulated:  # agent l reads u^1..u^{l-1} only
        later = previous.clone()
        later[:, 2] = (later[:, 2] + 1) % 4
        torch.testing.assert_close(net(features, later), logits)
        earlier = previous.clone()
        earlier[:, 0] = (earlier[:, 0] + 1) % 4
        assert torch.equal(net(features, earlier)[:, 0], logits[:, 0])
        assert not torch.equal(net(features, earlier)[:, 1], logits[:, 1])


def test_network_policy_is_the_same_for_every_batching():
    problem = grid()
    torch.manual_seed(2)
    policy = NetworkPolicy(problem, PolicyNetwork(problem.num_agent_features, 3, 5, [64, 64]))
    x = problem.initial_states(2 * BLOCK + 123, torch.Generator().manual_seed(0))
    whole = policy(x)
    assert torch.equal(torch.cat([policy(block) for block in x.split(777)]), whole)
    assert torch.equal(policy(x.reshape(3, -1, x.shape[-1]) if len(x) % 3 == 0 else x[None]).reshape(-1, 3), whole)


def test_the_spiders_view_is_egocentric_and_sorted():
    problem = grid()
    x = problem.make_state(spiders=[[0, 0], [9, 9], [0, 9]], flies=[[5, 5], None, [0, 2], [9, 7], None, [1, 1]])
    view = problem.agent_features(x[None])[0]  # [3, F]
    assert view.shape == (3, problem.num_agent_features)
    f = 6
    own, flies = view[:, :2], view[:, 2 : 2 + 3 * f].reshape(3, f, 3)
    alive, others, mates = view[:, 2 + 3 * f : 2 + 4 * f], view[:, 2 + 4 * f : 2 + 5 * f], view[:, 2 + 5 * f :]
    assert own.tolist() == [[0, 0], [1, 1], [0, 1]]
    # spider 0 at (0, 0): flies at distances 2 (1, 1), 2 (0, 2), 10 (5, 5), 16 (9, 7); the slot order breaks the tie
    assert (flies[0, :, 2] * 18).round().tolist() == [2, 2, 10, 16, 0, 0]
    assert (flies[0, :4, :2] * 9).round().tolist() == [[0, 2], [1, 1], [5, 5], [9, 7]]
    assert alive.tolist() == [[1, 1, 1, 1, 0, 0]] * 3
    # the nearest other spider to spider 0's nearest fly (0, 2): spider 2 at (0, 9), distance 7
    assert round(float(others[0, 0] * 18)) == 7
    assert (mates[0] * 9).round().tolist() == [9, 9, 0, 9]  # spiders 1 and 2 seen from spider 0
    assert (flies[:, 4:] == 0).all() and (others[:, 4:] == 0).all()


def test_the_spiders_view_does_not_depend_on_the_flies_slots():
    problem = grid()
    x = problem.initial_states(500, torch.Generator().manual_seed(4))
    shuffled = torch.cat([x[:, :3], x[:, 3:][:, torch.randperm(6, generator=torch.Generator().manual_seed(5))]], 1)
    distances = problem.agent_features(x)[..., 2:20].reshape(500, 3, 6, 3)[..., 2]
    untied = (distances[..., 1:] != distances[..., :-1]).all(-1).all(-1)  # no two flies at one distance
    assert untied.sum() > 10
    assert torch.equal(problem.agent_features(x)[untied], problem.agent_features(shuffled)[untied])


def test_the_default_view_is_the_state_features_for_every_agent():
    problem = Repair(layout=(3, 3), robots=2, levels=3, deterioration=0.3)
    x = problem.initial_states(4, torch.Generator().manual_seed(0))
    view = problem.agent_features(x)
    assert view.shape == (4, 2, problem.num_features)
    assert torch.equal(view[:, 0], problem.features(x)) and torch.equal(view[:, 1], problem.features(x))
    assert torch.equal(policy_features(problem, x, "state"), view)


def plain_view(problem, state: list[int]) -> list[list[float]]:
    """The spiders' egocentric view of one state, spider by spider in plain Python: the oracle of
    the batched table-driven `agent_features`."""
    m, f, size = problem.num_spiders, problem.num_flies, problem.size
    scale = [max(s - 1, 1) for s in size]
    reach = sum(scale)

    def coords(cell):
        return [cell // size[1], cell % size[1]] if len(size) == 2 else [cell]

    spiders, flies = [coords(c) for c in state[:m]], [None if c < 0 else coords(c) for c in state[m:]]

    def distance(a, b):
        return sum(abs(i - j) for i, j in zip(a, b))

    views = []
    for l, s in enumerate(spiders):
        order = sorted(range(f), key=lambda j: (flies[j] is None, 0 if flies[j] is None else distance(s, flies[j]), j))
        view = [c / k for c, k in zip(s, scale)]
        for j in order:
            fly = flies[j]
            view += (
                [0.0] * (len(s) + 1)
                if fly is None
                else [*[(a - b) / k for a, b, k in zip(fly, s, scale)], distance(s, fly) / reach]
            )
        view += [0.0 if flies[j] is None else 1.0 for j in order]
        view += (
            [
                0.0 if flies[j] is None else min(distance(o, flies[j]) for i, o in enumerate(spiders) if i != l) / reach
                for j in order
            ]
            if m > 1
            else [0.0] * f
        )
        for i, o in enumerate(spiders):
            if i != l:
                view += [(a - b) / k for a, b, k in zip(o, s, scale)]
        views.append(view)
    return views


@pytest.mark.parametrize("size, spiders, flies", [((10, 10), 3, 6), ((10, 10), 1, 3), (12, 2, 2), ((6, 9), 5, 10)])
def test_the_spiders_view_equals_a_plain_python_computation(size, spiders, flies):
    problem = SpidersAndFlies(size=size, spiders=spiders, flies=flies, fly_motion="random")
    generator = torch.Generator().manual_seed(3)
    x = problem.initial_states(40, generator)
    for _ in range(6):  # later states have caught flies and spiders on one cell
        u = torch.randint(problem.num_controls, (40, spiders), generator=generator)
        x = torch.cat([x, problem.step(x[-40:], u, problem.sample_disturbance((40,), generator))[0]])
    view = problem.agent_features(x)
    expected = torch.tensor([plain_view(problem, state) for state in x.tolist()])
    torch.testing.assert_close(view, expected)
    assert (x[:, spiders:] < 0).any(), "some states should hold caught flies"


@pytest.mark.parametrize("forbid", [False, True])
def test_network_policy_is_the_masked_argmax_of_the_logits(forbid):
    def mask_without_control_2(self, x):
        mask = SpidersAndFlies.control_mask(self, x).clone()
        mask[..., 2] = False
        return mask

    cls = type("Masked", (SpidersAndFlies,), {"control_mask": mask_without_control_2}) if forbid else SpidersAndFlies
    problem = cls(size=(10, 10), spiders=3, flies=6, fly_motion="random")
    torch.manual_seed(3)
    network = PolicyNetwork(problem.num_agent_features, 3, 5, [16])
    x = problem.initial_states(3000, torch.Generator().manual_seed(1))
    with torch.no_grad():
        logits = network(policy_features(problem, x)).masked_fill(~problem.control_mask(x), float("-inf"))
    chosen = NetworkPolicy(problem, network)(x)
    assert torch.equal(chosen, logits.argmax(-1))
    assert (chosen != 2).all() if forbid else (chosen == 2).any()
