"""The generic egocentric view `policy.view=entities` (`marl_api.policies.entities`): an agent's
logits do not depend on the order of the other entities, on where the whole scene lies, or on an
absent entity's values; the view trains, exports and deploys as the hand-written one does;
`check_problem` checks `Problem.entities`; a problem without entities is refused before any work."""

from pathlib import Path

import pytest
import torch

from couriers_entities import CouriersEntities
from marl_api import check_problem
from marl_api.backends.exported import load_export
from marl_api.policies.entities import FLAGS, Entities, egocentric, entity_layout
from marl_api.policies.networks import NetworkPolicy, PolicyNetwork, masked, policy_features
from marl_api.problems import Pursuit, Repair, SpidersAndFlies
from marl_api.problems.check import ContractError
from marl_api.problems.base import Problem
from marl_api.training import checkpoint, setup
from marl_api.training.export import export_program, export_run, programs
from marl_api.training.load import trained
from marl_api.training.state import chosen_view
from marl_api.validation import ConfigError
from train_helpers import TINY, train_in_process

SHARING = ["separate", "shared"]


def grid():
    return SpidersAndFlies(size=(10, 10), spiders=3, flies=6, fly_motion="random")


def network(problem, sharing="separate", heuristic_input=False, reformulated=False, seed=0):
    torch.manual_seed(seed)
    n, width = entity_layout(problem)
    return PolicyNetwork(
        n * width,
        problem.num_agents,
        problem.num_controls,
        [32, 16],
        sharing=sharing,
        view="entities",
        heuristic_input=heuristic_input,
        reformulated=reformulated,
        entity_width=width,
    )


def logits(net, features):
    """Every agent's logits twice: all agents at once, and each alone (its exported program's)."""
    with torch.no_grad():
        return net(features), torch.stack([net.agent_logits(features[:, l], l) for l in range(net.num_agents)], 1)


def test_the_rows_are_egocentric_and_flagged():
    problem = grid()
    x = problem.make_state(spiders=[[0, 0], [9, 9], [0, 9]], flies=[[5, 5], None, [0, 2], [9, 7], None, [1, 1]])
    rows = egocentric(problem.entities(x[None]), 3)[0]  # [m, n, FLAGS + d + f]
    n, width = entity_layout(problem)
    assert rows.shape == (3, n, width) and width == FLAGS + 2 + 2
    present, relative, absolute, own, agent = rows[..., 0], rows[..., 1:3], rows[..., 3:5], rows[..., 5], rows[..., 6]
    assert present.tolist() == [[1, 1, 1, 1, 0, 1, 1, 0, 1]] * 3
    assert (relative[1] * 9).round().tolist()[:4] == [[-9, -9], [0, 0], [-9, 0], [-4, -4]]  # seen from (9, 9)
    assert (absolute[0, 3] * 9).round().tolist() == [5, 5]
    assert own.tolist() == torch.eye(3, 9).tolist() and agent.tolist() == [[1, 1, 1, 0, 0, 0, 0, 0, 0]] * 3
    assert (rows[:, [4, 7]] == 0).all()  # caught flies: zeros


@pytest.mark.parametrize("sharing", SHARING)
def test_shuffling_the_other_entities_leaves_every_agents_logits(sharing):
    problem = grid()
    net = network(problem, sharing)
    x = problem.initial_states(300, torch.Generator().manual_seed(1))
    x = problem.step(x, problem.base_policy()(x), problem.sample_disturbance((300,), torch.Generator()))[0]
    order = torch.randperm(6, generator=torch.Generator().manual_seed(2))
    shuffled = torch.cat([x[:, :3], x[:, 3:][:, order]], 1)  # the flies' slots permuted
    before, after = policy_features(problem, x, "entities"), policy_features(problem, shuffled, "entities")
    assert not torch.equal(before, after)
    for a, b in zip(logits(net, before), logits(net, after)):
        torch.testing.assert_close(a, b)


def random_scene(seed: int, presence: float):
    """`(positions [50, 7, 2], features [50, 7, 3], present [50, 7], generator)`: 50 random scenes of
    7 entities, the 2 agents always present, the others with probability `presence`."""
    generator = torch.Generator().manual_seed(seed)
    positions, features = torch.rand(50, 7, 2, generator=generator), torch.rand(50, 7, 3, generator=generator)
    present = torch.rand(50, 7, generator=generator) < presence
    present[:, :2] = True
    return positions, features, present, generator


def scene_network(sharing: str) -> PolicyNetwork:
    """A policy network of the 2 agents of `random_scene`, 4 controls, on the entity view."""
    return PolicyNetwork(7 * (FLAGS + 5), 2, 4, [16, 8], sharing=sharing, view="entities", entity_width=FLAGS + 5)


def nearest_others(positions, present, agent: int, nearest: int) -> list[list[int]]:
    """For each scene, the `nearest` present entities nearest to `agent`, nearest first (by brute force)."""
    distance = (positions - positions[:, agent : agent + 1]).norm(dim=-1)
    return [
        sorted(
            (e for e in range(positions.shape[1]) if e != agent and present[b, e]), key=lambda e: float(distance[b, e])
        )[:nearest]
        for b in range(len(positions))
    ]


def test_nearest_keeps_the_agents_own_row_then_the_nearest_present_entities():
    positions, features, present, _ = random_scene(5, 0.5)
    rows = egocentric(Entities(positions, features, present), 2)  # [50, 2, 7, width]
    cut = egocentric(Entities(positions, features, present), 2, nearest=3)
    assert cut.shape == (50, 2, 4, FLAGS + 5)
    for l in range(2):
        for b, nearest in enumerate(nearest_others(positions, present, l, 3)):
            expected = torch.cat([rows[b, l, [l, *nearest]], torch.zeros(3 - len(nearest), FLAGS + 5)])
            assert torch.equal(cut[b, l], expected)
    assert egocentric(Entities(positions, features, present), 2, nearest=6).shape == rows.shape  # nothing cut


def test_an_absent_agent_keeps_its_own_row_first_as_zeros_under_nearest():
    positions, features, present, generator = random_scene(7, 0.9)
    present[:, 1] = False  # agent 1 is absent: its own row, still first, reads as zeros
    cut = egocentric(Entities(positions, features, present), 2, nearest=3)
    assert (cut[:, 1, 0] == 0).all() and (cut[:, 1, 1:, 0] == 1).any()  # then the present ones
    garbage = Entities(
        positions.index_fill(1, torch.tensor([1]), 1e6), features.index_fill(1, torch.tensor([1]), 7.0), present
    )
    assert torch.equal(egocentric(garbage, 2, nearest=3)[:, 0], cut[:, 0])  # agent 0's view ignores it


@pytest.mark.parametrize("sharing", SHARING)
def test_a_network_on_the_nearest_entities_ignores_their_order_and_the_far_ones(sharing):
    positions, features, present, generator = random_scene(6, 0.8)
    torch.manual_seed(0)
    width = FLAGS + 5
    net = PolicyNetwork(3 * width, 2, 4, [16, 8], sharing=sharing, view="entities", entity_width=width, nearest=2)
    rows = egocentric(Entities(positions, features, present), 2, nearest=2).flatten(-2)
    order = torch.cat([torch.arange(2), 2 + torch.randperm(5, generator=generator)])
    seen = torch.zeros(50, 7, dtype=torch.bool)
    for l in range(2):
        for b, nearest in enumerate(nearest_others(positions, present, l, 2)):
            seen[b, [l, *nearest]] = True
    far = positions + 100 * (~seen).unsqueeze(-1)  # every entity that neither agent reads moves away
    for other in (
        Entities(positions[:, order], features[:, order], present[:, order]),
        Entities(far, features, present),
    ):
        for a, b in zip(logits(net, rows), logits(net, egocentric(other, 2, nearest=2).flatten(-2))):
            torch.testing.assert_close(a, b)


@pytest.mark.parametrize("sharing", SHARING)
def test_translating_the_scene_leaves_the_logits_when_positions_enter_relatively(sharing):
    positions, features, present, _ = random_scene(3, 0.7)
    net = scene_network(sharing)
    rows = egocentric(Entities(positions, features, present), 2).flatten(-2)
    moved = egocentric(Entities(positions + torch.tensor([3.0, -1.5]), features, present), 2).flatten(-2)
    for a, b in zip(logits(net, rows), logits(net, moved)):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("sharing", SHARING)
def test_an_absent_entitys_values_do_not_matter(sharing):
    positions, features, present, generator = random_scene(4, 0.6)
    garbage = Entities(
        torch.where(present.unsqueeze(-1), positions, 1e6 * torch.randn(50, 7, 2, generator=generator)),
        torch.where(present.unsqueeze(-1), features, float("nan")),
        present,
    )
    rows = egocentric(Entities(positions, features, present), 2)
    assert torch.equal(egocentric(garbage, 2), rows)
    net = scene_network(sharing)
    noisy = rows.clone()  # the network's input itself: an absent row's values past its present flag
    noisy[..., 1:] = torch.where(present.unsqueeze(-2).unsqueeze(-1), rows[..., 1:], float("inf"))
    for a, b in zip(logits(net, rows.flatten(-2)), logits(net, noisy.flatten(-2))):
        assert torch.equal(a, b)


@pytest.mark.parametrize("sharing", SHARING)
@pytest.mark.parametrize("heuristic_input, reformulated", [(False, False), (True, False), (False, True)])
def test_each_agents_logits_come_from_its_own_input_and_export(sharing, heuristic_input, reformulated):
    problem = grid()
    net = network(problem, sharing, heuristic_input, reformulated)
    x = problem.initial_states(40, torch.Generator().manual_seed(5))
    features, valid = policy_features(problem, x, "entities", heuristic_input), problem.control_mask(x)
    previous = torch.randint(5, (40, 3), generator=torch.Generator().manual_seed(6))
    with torch.no_grad():
        everyone = net(features, previous)
    for name, (module, inputs) in programs(problem, net, problem.base_policy(), None, x).items():
        if name.startswith("signaling_agent_"):
            agent = int(name.rsplit("_", 1)[1])
            args = (features[:, agent], valid[:, agent], *((previous,) if reformulated else ()))
            with torch.no_grad():
                expected = masked(net.agent_logits(*args[:1], agent, previous), valid[:, agent])
            torch.testing.assert_close(expected, masked(everyone[:, agent], valid[:, agent]))
            assert torch.equal(export_program(module, inputs).module()(*args), expected)
    policy = NetworkPolicy(problem, net)
    assert torch.equal(
        export_program(*programs(problem, net, None, None, x)["policy"]).module()(features, valid), policy(x)
    )


@pytest.fixture(scope="module")
def entity_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("entities")
    # keep_better=false: mu^1 is the run's policy (a network), whatever it costs
    overrides = ["trainer.iterations=1", "trainer.gif=false", "trainer.keep_better=false", "policy.view=entities"]
    overrides.append("policy.nearest=2")  # each agent reads 3 of the entities
    train_in_process(root / "run", [*TINY, *overrides])
    saved = checkpoint.load(root / "run" / "iter_0000.pt")
    run = trained(saved)
    export_run(run.problem, run.policy_net, run.base, run.value_net, saved, root / "export")
    return root, run


def test_a_run_with_the_entities_view_exports_agents_that_decide_as_the_checkpoint(entity_run):
    root, run = entity_run
    assert run.policy_net.view == "entities" and run.policy_net.encoder is not None
    deployed = load_export(Path(root / "export"))
    x = run.problem.initial_states(300, torch.Generator().manual_seed(7))
    features = policy_features(run.problem, x, **run.policy_net.inputs)
    assert features.shape[-1] == 3 * entity_layout(run.problem)[1] + run.problem.num_agents * run.problem.num_controls
    valid = run.problem.control_mask(x)
    assert deployed.metadata["signaling_policy"] == "network"
    assert torch.equal(deployed.signaling_policy(x), run.policy(x))
    for l in range(run.problem.num_agents):
        agent = torch.export.load(root / "export" / f"signaling_agent_{l}.pt2").module()
        with torch.no_grad():
            logits = masked(run.policy_net.agent_logits(features[:, l], l), valid[:, l])
            # as the network defers to the heuristic where it is unsure (the run's threshold)
            assert torch.equal(agent(features[:, l], valid[:, l]), run.policy_net.deferred(logits, features[:, l], l))
    metadata = deployed.metadata["features"]
    assert metadata["view"] == "entities" and metadata["policy"] == features.shape[-1] and metadata["nearest"] == 2
    assert metadata["policy_layout"].startswith("a row an agent: Agent l's own row, then those of the 2 present")


def test_a_run_written_before_nearest_existed_reads_every_entity(entity_run, tmp_path):
    root, run = entity_run
    saved = checkpoint.load(root / "run" / "iter_0000.pt")
    del saved["config"]["policy"]["nearest"]
    assert trained(saved).policy_net.nearest is None
    typed = setup.typed_config(saved["config"], setup.compose_training(overrides=["policy.nearest=5"]))
    assert typed.policy.nearest is None


def test_the_entities_view_is_refused_before_any_work_for_a_problem_without_entities(tmp_path):
    with pytest.raises(ConfigError, match=r"policy.view=entities needs a problem that describes its entities.*Repair"):
        train_in_process(tmp_path / "run", ["problem=repair_small", "trainer=smoke", "policy.view=entities"])
    assert list((tmp_path / "run").iterdir()) == []


def test_the_shipped_problems_and_the_held_out_couriers_describe_their_entities():
    for problem in (grid(), Pursuit(x_size=8, y_size=8, n_evaders=4, n_pursuers=3), CouriersEntities()):
        check_problem(problem)  # entities included
        x = problem.initial_states(6, torch.Generator().manual_seed(8))
        n, width = entity_layout(problem)
        assert policy_features(problem, x, "entities").shape == (6, problem.num_agents, n * width)
        assert NetworkPolicy(problem, network(problem)).__call__(x).shape == (6, problem.num_agents)
    couriers = CouriersEntities(size=4, couriers=2, packages=3)
    assert type(couriers)(**couriers.config()).config() == couriers.config()
    positions, features, present = couriers.entities(couriers.initial_states(2, torch.Generator().manual_seed(9)))
    assert positions.shape == (2, 2 + 3 + 1, 2) and features[:, -1, -1].tolist() == [1.0, 1.0]  # the depot last
    assert Repair(layout=(3, 3), robots=2, levels=3, deterioration=0.3).entities(torch.zeros(1, 1)) is None


def flies_first(self, x):
    positions, features, present = SpidersAndFlies.entities(self, x)
    order = torch.arange(positions.shape[-2]).roll(-self.num_agents)
    return Entities(positions[..., order, :], features[..., order, :], present[..., order])


def one_entity_a_live_fly(self, x):
    positions, features, present = SpidersAndFlies.entities(self, x)
    keep = int(present[0].sum())  # as many entities as the first state has present
    return Entities(positions[..., :keep, :], features[..., :keep, :], present[..., :keep])


def present_as_floats(self, x):
    positions, features, present = SpidersAndFlies.entities(self, x)
    return Entities(positions, features, present.float())


def infinite_caught_flies(self, x):
    positions, features, present = SpidersAndFlies.entities(self, x)
    return Entities(torch.where(present.unsqueeze(-1), positions, float("inf")), features, present)


def centred_on_the_batch(self, x):
    positions, features, present = SpidersAndFlies.entities(self, x)
    return Entities(positions - positions.mean(0), features, present)


def plain_tensor(self, x):
    return SpidersAndFlies.entities(self, x).positions


@pytest.mark.parametrize(
    "method, message",
    [
        (flies_first, "entities: entity 0 is absent at the non-terminal state"),
        (one_entity_a_live_fly, "are fixed by the problem"),
        (present_as_floats, "present bool[n, N]"),
        (infinite_caught_flies, "entities: positions and features must be finite"),
        (centred_on_the_batch, "entities: a state's entities depend on the other states of the batch"),
        (plain_tensor, "entities: must return Entities(positions, features, present)"),
    ],
)
def test_check_problem_catches_a_broken_entities(method, message):
    broken = type("BrokenEntities", (SpidersAndFlies,), {"entities": method})(size=5, spiders=2, flies=3)
    with pytest.raises(ContractError) as caught:
        check_problem(broken)
    assert any(message in failure for failure in caught.value.failures), caught.value.failures


def test_view_auto_is_the_problems_own_agent_view_else_its_entities():
    """`policy.view=auto` (the default): a problem that writes `agent_features` keeps it, one that
    only describes its entities gets the library's entity view, one with neither reads
    `features(x)` (the default `agent_features`); the run's config records the choice."""

    class OnlyEntities(CouriersEntities):
        agent_features = Problem.agent_features

    assert chosen_view(SpidersAndFlies()) == "agent"
    assert chosen_view(CouriersEntities()) == "agent"
    assert chosen_view(OnlyEntities()) == "entities"
    assert chosen_view(Pursuit()) == "entities"
    assert chosen_view(Repair(layout=[2, 2])) == "agent"
    cfg = setup.compose_training(overrides=["problem=pursuit"])
    assert cfg.policy.view == "auto"
    setup.prepare(cfg)
    assert cfg.policy.view == "entities"
