"""The Q-factor engine (eq. 5 with the truncation of Section II-F) and the work the rollout
controllers do with it (eqs. 5 and 8, Sections II-E and IV-B, eqs. 10, 24)."""

import itertools
import math

import pytest
import torch

from marl_api.problems import Repair, SpidersAndFlies
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout, Work, q_factors
from marl_api.rollout.base import argmin_prefer, significant_argmin

ALPHA = 0.9


def random_flies(**kw):
    return SpidersAndFlies(size=(5, 5), spiders=2, flies=2, fly_motion="random", **kw)


def random_repair(**kw):
    return Repair(layout=(3, 3), robots=2, levels=3, deterioration=0.3, **kw)


def split_path():
    """Two robots in the middle of the path 0 - 1 - 2 - 3 - 4, damage 1 at both ends, no
    deterioration: the base policy sends both robots left (control 1), then both right."""
    p = Repair(
        sites=5,
        edges=[[i, i + 1] for i in range(4)],
        robots=2,
        levels=1,
        deterioration=0.0,
        discount=ALPHA,
        robot_start=[2, 2],
        damage_start=[1, 0, 0, 0, 1],
    )
    return p, p.initial_states(1)


def all_candidates(problem, states):
    joint = torch.tensor(list(itertools.product(range(problem.num_controls), repeat=problem.num_agents)))
    return joint.expand(states, -1, -1)


# -- common random numbers and chunking -------------------------------------------------------
def test_identical_candidates_get_identical_q_factors_with_random_flies():
    p = random_flies()
    x = p.initial_states(4, torch.Generator().manual_seed(0))
    u = torch.randint(5, (4, 1, 2), generator=torch.Generator().manual_seed(1))
    result = q_factors(p, x, torch.cat([u, u], dim=1), p.base_policy(), samples=8, seed=3)
    assert torch.equal(result.mean[:, 0], result.mean[:, 1])
    assert (result.stderr > 0).all()  # the flies really move at random


def test_a_candidates_q_factor_does_not_depend_on_the_other_candidates():
    p = random_repair()
    x = p.initial_states(3, torch.Generator().manual_seed(0))
    candidates = all_candidates(p, 3)
    together = q_factors(p, x, candidates, p.base_policy(), samples=5, truncation=4, seed=7)
    alone = q_factors(p, x, candidates[:, 6:7], p.base_policy(), samples=5, truncation=4, seed=7)
    assert torch.equal(together.mean[:, 6:7], alone.mean)


@pytest.mark.parametrize("make, truncation", [(random_flies, None), (random_repair, 5)])
def test_chunking_by_max_batch_leaves_results_bit_equal(make, truncation):
    p = make()
    x = p.initial_states(3, torch.Generator().manual_seed(0))
    candidates = all_candidates(p, 3)
    runs = []
    for max_batch in (1 << 16, 1000, 7, 1):
        work = Work()
        result = q_factors(
            p, x, candidates, p.base_policy(), samples=4, truncation=truncation, seed=11, max_batch=max_batch, work=work
        )
        runs.append((result, work))
    reference, reference_work = runs[0]
    for result, work in runs[1:]:
        assert torch.equal(result.mean, reference.mean) and torch.equal(result.stderr, reference.stderr)
        assert work == reference_work


# -- exactness, truncation, termination -------------------------------------------------------
def test_one_sample_is_exact_for_a_deterministic_problem():
    p, x = split_path()
    assert p.is_deterministic
    candidates = torch.tensor([[[1, 1], [1, 2], [2, 1]]])
    work = Work()
    result = q_factors(p, x, candidates, p.base_policy(), samples=16, truncation=10, work=work)
    # base (both left): damage 2 after stage 0, then 1 for four stages until both robots reach site 4
    base = 2 + ALPHA + ALPHA**2 + ALPHA**3 + ALPHA**4
    assert result.mean.tolist() == [pytest.approx([base, 2.0, 2.0], rel=1e-12)]
    assert result.stderr.tolist() == [[0.0, 0.0, 0.0]]
    assert work.agent_steps == 3 * 11 * 2  # one trajectory a candidate, not 16


def test_truncation_adds_the_terminal_cost_at_x_T_plus_1_discounted_by_alpha_to_the_T_plus_1():
    p, x = split_path()
    base = torch.tensor([[[1, 1]]])

    def robot_0_site(y):
        return 10.0 * y[..., 0].double()

    # robot 0's site after stages 0, 1, 2: 1, 0, 1
    for truncation, expected in [(0, 2 + ALPHA * 10), (1, 2 + ALPHA), (2, 2 + ALPHA + ALPHA**2 + ALPHA**3 * 10)]:
        result = q_factors(p, x, base, p.base_policy(), truncation=truncation, terminal_cost=robot_0_site)
        assert result.mean.item() == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("truncation", [0, 1, 3])
def test_a_constant_terminal_cost_adds_exactly_its_discounted_value(truncation):
    p = random_repair()
    x = p.initial_states(3, torch.Generator().manual_seed(0))
    candidates = all_candidates(p, 3)
    settings = dict(samples=6, truncation=truncation, seed=5)
    without = q_factors(p, x, candidates, p.base_policy(), **settings)
    with_cost = q_factors(
        p, x, candidates, p.base_policy(), terminal_cost=lambda y: torch.full(y.shape[:1], 7.0), **settings
    )
    difference = with_cost.mean - without.mean
    assert torch.allclose(difference, torch.full_like(difference, 7.0 * p.discount ** (truncation + 1)), atol=1e-9)


def stationary_line():
    """Spiders at 0 and 7 of a line of 8, flies fixed at 2 and 5; controls 0 left, 1 right."""
    return SpidersAndFlies(size=8, spiders=2, flies=2, fly_motion="stationary", spider_start=[0, 7], fly_start=[2, 5])


def test_terminated_trajectories_leave_the_batch():
    p = stationary_line()
    x = p.initial_states(1)
    # (right, left): both flies caught at stage 2. (left, right): both spiders blocked at the ends
    # for one stage, then 2 stages. (right, right): spider 1 blocked, catches its fly at stage 3.
    candidates = torch.tensor([[[1, 0], [0, 1], [1, 1]]])
    work = Work()
    result = q_factors(p, x, candidates, p.base_policy(), samples=5, work=work)
    assert result.mean.tolist() == [[2.0, 3.0, 3.0]]
    assert work.q_factors == 3 and work.agent_steps == (2 + 3 + 3) * 2
    work = Work()
    truncated = q_factors(
        p,
        x,
        candidates,
        p.base_policy(),
        truncation=1,
        work=work,
        terminal_cost=lambda y: torch.full(y.shape[:1], 10.0),
    )
    assert truncated.mean.tolist() == [[2.0, 12.0, 12.0]]  # no terminal cost once terminated
    assert work.agent_steps == (2 + 2 + 2) * 2


def test_untruncated_trajectories_that_do_not_terminate_are_reported():
    p = stationary_line()

    def outward(y):  # both spiders push against their ends of the line
        return torch.tensor([0, 1]).repeat(len(y), 1)

    work = Work()
    q = q_factors(p, p.initial_states(1), torch.tensor([[[0, 1]]]), outward, max_steps=50, work=work)
    assert work.unfinished == 1 and q.mean.item() == 50.0  # cut at max_steps: the cost so far, 1 a stage
    cut = q_factors(
        p,
        p.initial_states(1),
        torch.tensor([[[0, 1]]]),
        outward,
        max_steps=50,
        terminal_cost=lambda y: torch.full(y.shape[:1], 7.0),
    )
    assert cut.mean.item() == 57.0  # with a terminal cost, J~ where the trajectory was cut


def test_a_rollout_of_a_base_that_loops_warns_once_naming_the_controller(caplog):
    p = stationary_line()

    def outward(y):
        return torch.tensor([0, 1]).repeat(len(y), 1)

    controller = MultiagentRollout(p, outward, samples=1, max_steps=40)
    x = p.initial_states(3)
    with caplog.at_level("WARNING", logger="marl_api.rollout.base"):
        controller(x, torch.Generator().manual_seed(0))
        controller(x, torch.Generator().manual_seed(1))
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and said[0].startswith("MultiagentRollout(base_policy=") and "max_steps=40" in said[0]
    assert controller.work.unfinished > 0


def test_stderr_is_the_sample_standard_deviation_over_root_n():
    # one robot on site 0 of the edge 0 - 1; site 1 at level 1 rises with probability 1/2, so a
    # one-stage Q-factor is 1 + (a Bernoulli(1/2)) and its sample mean says how many rose
    p = Repair(sites=2, edges=[[0, 1]], robots=1, levels=3, deterioration=[0.0, 0.5])
    x = p.make_state(robots=[0], damage=[0, 1]).unsqueeze(0)
    stay = torch.zeros(1, 1, 1, dtype=torch.long)
    n = 400
    result = q_factors(p, x, stay, p.base_policy(), samples=n, truncation=0, seed=2)
    rose = round((result.mean.item() - 1) * n)
    assert 0 < rose < n
    std = math.sqrt(rose * (n - rose) / (n * (n - 1)))
    assert result.stderr.item() == pytest.approx(std / math.sqrt(n), rel=1e-9)
    assert q_factors(p, x, stay, p.base_policy(), samples=1, truncation=0).stderr.item() == 0.0


# -- Q-factor counts of the controllers -------------------------------------------------------
def grid_flies():
    return SpidersAndFlies(size=(5, 5), spiders=3, flies=2, fly_motion="stationary")


@pytest.mark.parametrize(
    "make, per_decision",
    [
        (lambda p: StandardRollout(p, p.base_policy(), truncation=2), 5**3),
        # m (q - 1) + 1 a round: each agent after the first has its current control's Q-factor;
        # optimised, (q - 1) m (m + 1) / 2 + 1: the joint control u is simulated once
        (lambda p: MultiagentRollout(p, p.base_policy(), truncation=2), 3 * 4 + 1),
        (lambda p: MultiagentRollout(p, p.base_policy(), order=[2, 0, 1], truncation=2), 3 * 4 + 1),
        (lambda p: MultiagentRollout(p, p.base_policy(), order="optimized", truncation=2), 4 * 3 * 4 // 2 + 1),
        (lambda p: MultiagentRollout(p, p.base_policy(), passes=2, truncation=2), 2 * 3 * 4 + 1),
        (lambda p: MultiagentRollout(p, p.base_policy(), passes=3, truncation=2), 3 * 3 * 4 + 1),
        (lambda p: AutonomousRollout(p, p.base_policy(), truncation=2), 3 * 5),
    ],
)
def test_q_factor_counts_per_decision(make, per_decision):
    p = grid_flies()
    x = p.initial_states(4, torch.Generator().manual_seed(0))
    controller = make(p)
    controller(x, torch.Generator().manual_seed(0))
    assert controller.work.decisions == 4
    assert controller.work.q_factors == 4 * per_decision


def test_masks_remove_candidates_on_repair_corners():
    """Robot sites (corner, corner), (corner, centre), (top edge, centre) of a 3x3 grid: 3, 3, 5 and
    4 valid controls."""
    p = Repair(layout=(3, 3), robots=2, levels=2, deterioration=0.0)
    x = torch.stack([p.make_state(robots=r, damage=[1] * 9) for r in ([0, 8], [0, 4], [1, 4])])
    standard = StandardRollout(p, p.base_policy(), truncation=3)
    standard(x)
    assert standard.work.q_factors == 3 * 3 + 3 * 5 + 4 * 5
    assert standard.work.agent_steps == standard.work.q_factors * (3 + 1) * 2  # never terminates
    multiagent = MultiagentRollout(p, p.base_policy(), truncation=3)
    multiagent(x)
    assert multiagent.work.q_factors == (3 + 3 - 1) + (3 + 5 - 1) + (4 + 5 - 1)  # robot 2's current control carries


@pytest.mark.parametrize(
    "settings",
    [
        {"samples": 4, "truncation": 3},
        {"samples": 1, "truncation": 6},
        {"samples": 4, "truncation": 3, "passes": 2, "significance": 1.0},
    ],
    ids=["four_samples", "one_sample", "two_passes_significance"],
)
@pytest.mark.parametrize("make_problem", [random_flies, random_repair], ids=["flies", "repair"])
def test_the_carried_q_factor_decides_as_simulating_every_candidate(settings, make_problem):
    """Eq. 8 written out, every agent's q candidates simulated: the controls and each agent's
    Q-factors equal multiagent rollout's exactly, which simulates m (q - 1) + 1 a round."""
    p = make_problem()
    x = p.initial_states(6, torch.Generator().manual_seed(3))
    order = list(reversed(range(p.num_agents)))
    controller = MultiagentRollout(p, p.base_policy(), order=order, **settings)
    u, table = controller.decide_with_q_factors(x, 77)
    expected_u, mask = p.base_policy()(x).clone(), p.control_mask(x)
    expected_table = torch.full(mask.shape, float("inf"), dtype=torch.float64)
    for _ in range(settings.get("passes", 1)):
        for agent in order:
            candidates = controller.one_agent_candidates(expected_u.unsqueeze(1), torch.tensor([agent]))
            q = q_factors(
                p,
                x,
                candidates,
                p.base_policy(),
                samples=settings["samples"],
                truncation=settings.get("truncation"),
                seed=77,
                valid=mask[:, agent],
                reference=expected_u[:, agent],
            )
            expected_u[:, agent] = significant_argmin(q, expected_u[:, agent], settings.get("significance", 0.0))
            expected_table[:, agent] = q.mean
    assert torch.equal(u, expected_u) and torch.equal(table, expected_table)
    rounds = settings.get("passes", 1)
    assert controller.work.q_factors == rounds * int(mask.sum()) - (rounds * p.num_agents - 1) * len(x)


@pytest.mark.parametrize("passes", [1, 2])
@pytest.mark.parametrize("make_problem", [random_flies, random_repair], ids=["flies", "repair"])
def test_the_optimized_order_simulates_the_current_joint_control_once(passes, make_problem):
    """Section II-E written out, every remaining agent's q candidates simulated at every step:
    the controls and Q-factors equal the optimised order's exactly, which simulates the joint
    control u once a step (carried over after the first), not once per remaining agent."""
    p = make_problem()
    x = p.initial_states(6, torch.Generator().manual_seed(5))
    settings = {"samples": 4, "truncation": 3, "significance": 1.0}
    controller = MultiagentRollout(p, p.base_policy(), order="optimized", passes=passes, **settings)
    u, table = controller.decide_with_q_factors(x, 41)
    m, q, rows = p.num_agents, p.num_controls, torch.arange(len(x))
    expected_u, mask = p.base_policy()(x).clone(), p.control_mask(x)
    expected_table = torch.full(mask.shape, float("inf"), dtype=torch.float64)
    simulated = 0
    for _ in range(passes):
        done = torch.zeros(len(x), m, dtype=torch.bool)
        for _ in range(m):
            candidates = controller.one_agent_candidates(expected_u.unsqueeze(1).expand(-1, m, -1), torch.arange(m))
            valid = (mask & ~done.unsqueeze(-1)).reshape(len(x), m * q)
            mean = q_factors(p, x, candidates, p.base_policy(), samples=4, truncation=3, seed=41, valid=valid).mean
            simulated += int(valid.sum())
            first = (~done).long().argmax(-1)
            pick = argmin_prefer(mean, first * q + expected_u[rows, first])
            expected_u[rows, pick // q] = pick % q
            expected_table[rows, pick // q] = mean.view(len(x), m, q)[rows, pick // q]
            done[rows, pick // q] = True
    assert torch.equal(u, expected_u) and torch.equal(table, expected_table)
    # all of u's copies but one at every step, and that one too after the first step
    assert controller.work.q_factors == simulated - passes * m * (m + 1) // 2 * len(x) + len(x)


def test_standard_rollout_refuses_too_many_candidates():
    p = grid_flies()
    with pytest.raises(ValueError, match=r"q\^m = 5\^3 = 125 candidates, more than max_candidates=100"):
        StandardRollout(p, p.base_policy(), max_candidates=100)


# -- batched decisions equal one-state decisions ----------------------------------------------
CONTROLLERS = {
    "standard": lambda p: StandardRollout(p, p.base_policy(), samples=3, truncation=4),
    "multiagent": lambda p: MultiagentRollout(p, p.base_policy(), samples=3, truncation=4),
    "optimized": lambda p: MultiagentRollout(p, p.base_policy(), order="optimized", samples=3, truncation=4),
    "two_passes": lambda p: MultiagentRollout(p, p.base_policy(), passes=2, samples=3, truncation=4),
    "autonomous": lambda p: AutonomousRollout(p, p.base_policy(), samples=3, truncation=4),
}


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
@pytest.mark.parametrize("make_problem", [random_flies, random_repair], ids=["flies", "repair"])
def test_a_batch_of_states_gets_the_controls_each_state_gets_alone(name, make_problem):
    p = make_problem()
    x = p.initial_states(5, torch.Generator().manual_seed(4))
    controller = CONTROLLERS[name](p)
    batched = controller(x, torch.Generator().manual_seed(9))
    alone = torch.cat([controller(x[i : i + 1], torch.Generator().manual_seed(9)) for i in range(len(x))])
    assert torch.equal(batched, alone)


# -- paired standard errors and the significance rule ----------------------------------------
def test_paired_difference_standard_errors():
    p = random_flies()
    x = p.initial_states(6, torch.Generator().manual_seed(4))
    candidates = all_candidates(p, 6)[:, :5]
    reference = torch.tensor([0, 1, 2, 3, 4, 0])
    result = q_factors(p, x, candidates, p.base_policy(), samples=12, truncation=3, seed=9, reference=reference)
    plain = q_factors(p, x, candidates, p.base_policy(), samples=12, truncation=3, seed=9)
    assert torch.equal(plain.mean, result.mean) and plain.diff_stderr is None
    rows = torch.arange(6)
    assert (result.diff_stderr[rows, reference] == 0).all()  # a candidate against itself
    assert (result.diff_stderr > 0).sum() >= 12  # the flies move at random
    # the same candidate twice: common random numbers make the difference exactly zero
    twice = torch.cat([candidates[:, :1], candidates[:, :1]], dim=1)
    same = q_factors(p, x, twice, p.base_policy(), samples=12, truncation=3, seed=9, reference=torch.ones(6).long())
    assert (same.diff_stderr == 0).all()
    # sd(a - b) <= sd(a) + sd(b)
    assert (result.diff_stderr <= result.stderr + result.stderr[rows, reference].unsqueeze(1) + 1e-12).all()


def test_significance_is_the_plain_argmin_for_exact_q_factors():
    line = SpidersAndFlies(size=12, spiders=2, flies=2, fly_motion="stationary")
    x = line.initial_states(200, torch.Generator().manual_seed(0))
    base = line.base_policy()
    plain = MultiagentRollout(line, base, samples=1)(x)
    strict = MultiagentRollout(line, base, samples=1, significance=3.0)(x)
    assert torch.equal(plain, strict) and not torch.equal(plain, base(x))


def test_significance_keeps_the_base_control_unless_the_gain_is_clear():
    p = random_flies()
    x = p.initial_states(300, torch.Generator().manual_seed(2))
    base = p.base_policy()
    settings = dict(samples=8, truncation=4)
    generator = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    controllers = {z: MultiagentRollout(p, base, significance=z, **settings) for z in (0.0, 1.0, 2.0, 1e9)}
    u = {z: c(x, generator()) for z, c in controllers.items()}
    departures = {z: int((u[z] != base(x)).sum()) for z in u}
    assert departures[0.0] > departures[1.0] > departures[2.0] > 0
    assert departures[1e9] == 0
    work = controllers[2.0].work
    assert work.minimisations == 300 * p.num_agents
    assert work.departures == work.significant == departures[2.0]
    plain = controllers[0.0].work
    assert plain.departures == departures[0.0] and 0 < plain.significant < plain.departures


def test_autonomous_rollout_counts_and_applies_the_significance_rule_per_agent():
    p = random_flies()
    x = p.initial_states(100, torch.Generator().manual_seed(3))
    base = p.base_policy()
    loose = AutonomousRollout(p, base, samples=8, truncation=4)
    strict = AutonomousRollout(p, base, samples=8, truncation=4, significance=1e9)
    assert torch.equal(strict(x, torch.Generator().manual_seed(0)), base(x))
    u = loose(x, torch.Generator().manual_seed(0))
    assert loose.work.minimisations == 100 * p.num_agents and loose.work.departures == int((u != base(x)).sum())
    for agent in range(p.num_agents):
        assert torch.equal(loose.agent_decide(x, agent, 12345), loose.decide(x, 12345)[:, agent])


@pytest.mark.parametrize("significance", [-1.0, float("nan"), float("inf"), True, "2"])
def test_significance_refuses_bad_values(significance):
    p = random_flies()
    with pytest.raises(ValueError, match="significance"):
        MultiagentRollout(p, p.base_policy(), significance=significance)


def test_autonomous_rollout_falls_back_to_its_signaling_control_when_told():
    p = random_flies()
    x = p.initial_states(100, torch.Generator().manual_seed(6))
    base = p.base_policy()

    def signal(states):  # another policy: every spider stays
        return torch.zeros(len(states), p.num_agents, dtype=torch.long)

    settings = dict(samples=8, truncation=4, signaling_policy=signal)
    stubborn = AutonomousRollout(p, base, fallback="signal", significance=1e9, **settings)
    assert torch.equal(stubborn(x, torch.Generator().manual_seed(0)), signal(x))
    assert torch.equal(AutonomousRollout(p, base, significance=1e9, **settings)(x), base(x))
    # with the base policy as signaling policy the two fallbacks are one rule
    same = [
        AutonomousRollout(p, base, fallback=f, significance=1.0, samples=8, truncation=4) for f in ("base", "signal")
    ]
    assert torch.equal(same[0](x, torch.Generator().manual_seed(1)), same[1](x, torch.Generator().manual_seed(1)))
    with pytest.raises(ValueError, match="fallback"):
        AutonomousRollout(p, base, fallback="neither")
