"""The labels' significance rule is chosen by the networks it distils (`loop.chosen_rule`): each
rule of `trainer.alternative_significance` labels the same states with the same Q-factor samples,
its network is distilled from the same warm start, and the one that plays best alone on fresh
paired episodes goes on; an alternative only when it is clearly better (`evaluation.clearly_better`,
as for the deferral). Under a rule z > 0 the soft targets weigh each rival of the kept control by
z standard errors (`rollout.base.weighed`)."""

from __future__ import annotations

import torch
from omegaconf import OmegaConf

from marl_api.problems import SpidersAndFlies
from marl_api.rollout import MultiagentRollout
from marl_api.rollout.qfactors import Simulated, Work, q_factors
from marl_api.training import checkpoint, improve, loop, outputs
from marl_api.training.improve import Step
from train_helpers import TINY, train_in_process

RUN = [*TINY, "trainer.iterations=2", "trainer.gif=false"]
BASE_ONLY = 1e9  # a rule that no Q-factor gap with any noise passes: the labels are mostly the base's


def test_a_clearly_better_alternative_rule_replaces_the_first(tmp_path, monkeypatch):
    """The first rule's distillation is made to fail (its network all zeros: every spider stays, and
    only the flies that walk into one are caught); the alternative's network is kept, and it is the
    run's mu^{k+1}."""
    calls = []

    def first_fails(network, *args, **kwargs):
        loss = real_distil(network, *args, **kwargs)
        calls.append(len(calls))
        if len(calls) % 2 == 1:  # each iteration distils the first rule's labels, then the alternative's
            with torch.no_grad():
                for parameter in network.parameters():
                    parameter.zero_()
        return loss

    monkeypatch.setattr(loop, "distil", first_fails)
    entries = train_in_process(tmp_path / "run", [*RUN, "trainer.alternative_significance=[2.0]"])
    assert len(calls) == 4
    for entry in entries:
        rule = entry["train"]["label_rule"]
        first, alternative = rule["tried"]
        assert (
            rule["chosen"] == 1 and alternative["significance"] == 2.0 and first["mean_cost"] > alternative["mean_cost"]
        )
        assert alternative["vs_first"]["ci95"][1] < 0 and alternative["terminated"] > 0.9
        assert entry["policies"]["controllers"]["policy"]["terminated"] > 0.9  # the kept network is mu^{k+1}
        assert "kept 2" in outputs.iteration_table(entry)


real_distil = loop.distil


def test_an_alternative_that_is_not_clearly_better_leaves_the_run_as_without_it(tmp_path):
    """With the first rule kept, the network, the labels' loss and every evaluation are those of a
    run that tried no alternative, bit for bit: the alternative draws from no phase's generator."""
    plain = train_in_process(tmp_path / "plain", [*RUN, "trainer.alternative_significance=[]"])
    tried = train_in_process(tmp_path / "tried", [*RUN, f"trainer.alternative_significance=[{BASE_ONLY}]"])
    for a, b in zip(plain, tried):
        assert a["train"]["label_rule"] is None and b["train"]["label_rule"]["chosen"] == 0
        for key in ("eval", "policies"):
            assert a[key] == b[key] or _without_timings(a[key]) == _without_timings(b[key])
        assert a["train"]["policy_loss"] == b["train"]["policy_loss"]
    for name in ("iter_0000.pt", "iter_0001.pt"):
        weights = [checkpoint.load(tmp_path / run / name)["networks"]["policy"] for run in ("plain", "tried")]
        assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def _without_timings(block: dict) -> dict:
    """An evaluation's metrics without the seconds a decision took."""
    if isinstance(block, dict):
        return {k: _without_timings(v) for k, v in block.items() if k != "ms_per_decision"}
    return block


def test_labels_under_a_significance_rule_weigh_their_q_factors_by_its_margin():
    """`decide_with_q_factors(weigh=True)`: the same decision, each rival of the control an agent
    keeps by default charged `significance` standard errors of its paired difference to it, so the
    soft targets favour the kept control as the rule does; the plain argmin's table is the means."""
    problem = SpidersAndFlies(size=(5, 5), spiders=2, flies=2)
    x = problem.initial_states(64, torch.Generator().manual_seed(0))
    base = problem.base_policy()
    for significance in (0.0, 2.0):
        controller = MultiagentRollout(problem, base, samples=4, truncation=3, significance=significance)
        u, means = controller.decide_with_q_factors(x, 5)
        u_weighed, table = controller.decide_with_q_factors(x, 5, weigh=True)
        assert torch.equal(u, u_weighed)
        if significance == 0.0:
            assert torch.equal(table, means)
            continue
        finite = torch.isfinite(means)
        assert (table[finite] >= means[finite]).all() and (table[finite] > means[finite]).any()
        kept = base(x)[:, 0]  # agent 0's candidates are paired with the base's control
        rows = torch.arange(len(x))
        assert torch.equal(table[rows, 0, kept], means[rows, 0, kept])


def test_rules_labelled_together_share_trajectories_and_label_as_each_alone():
    """The improvement step labels under its rule and each alternative in one pass (`improved`):
    wherever the rules have chosen alike so far they read the same trajectories (`Simulated`), so
    each rule's controls, Q-factor tables and minimisations are those it computes alone, bit for
    bit, and the alternatives simulate fewer Q-factors than alone; for the fixed order, two passes,
    the optimised order and the reformulated problem."""
    problem = SpidersAndFlies(size=(5, 5), spiders=3, flies=2)
    x = problem.initial_states(96, torch.Generator().manual_seed(0))
    base = problem.base_policy()
    settings = {"samples": 4, "truncation": 3, "max_batch": 1 << 16, "significance": 0.0}
    for extra in ({"order": None, "passes": 1}, {"order": None, "passes": 2}, {"order": "optimized", "passes": 1}):
        rollout = OmegaConf.create({**settings, **extra})
        step = Step(problem, base, rollout, None, 32)
        works = [Work(), Work()]
        together = improve.multiagent_controls(step, x, torch.Generator().manual_seed(1), works, rivals=(2.0,))
        for z, pair, work in zip((0.0, 2.0), together, works):
            alone_work = Work()
            alone_step = Step(problem, base, OmegaConf.merge(rollout, {"significance": z}), None, 32)
            [alone] = improve.multiagent_controls(alone_step, x, torch.Generator().manual_seed(1), [alone_work])
            assert all(torch.equal(a, b) for a, b in zip(pair, alone)), extra
            tallies = ("minimisations", "departures", "significant", "decisions")
            assert all(getattr(work, key) == getattr(alone_work, key) for key in tallies)
            assert work.q_factors == alone_work.q_factors if z == 0.0 else work.q_factors < alone_work.q_factors
    step = Step(problem, base, OmegaConf.create({**settings, "order": None, "passes": 1}), None, 32)
    works = [Work(), Work()]
    together = improve.reformulated_controls(step, x, 0.3, torch.Generator().manual_seed(2), works, rivals=(2.0,))
    alone_step = Step(
        problem, base, OmegaConf.create({**settings, "order": None, "passes": 1, "significance": 2.0}), None, 32
    )
    alone_work = Work()
    [alone] = improve.reformulated_controls(alone_step, x, 0.3, torch.Generator().manual_seed(2), [alone_work])
    assert all(torch.equal(a, b) for a, b in zip(together[1], alone))
    assert works[1].q_factors < alone_work.q_factors


def test_a_memo_of_trajectories_gives_the_q_factors_of_simulating_them():
    """`q_factors(memo=...)`: candidates met again at the same states and seed are read, not
    simulated (nor counted), and the Q-factors are those of simulating them."""
    problem = SpidersAndFlies(size=(5, 5), spiders=2, flies=2)
    x = problem.initial_states(40, torch.Generator().manual_seed(3))
    base, q = problem.base_policy(), problem.num_controls
    generator = torch.Generator().manual_seed(4)
    joint = torch.stack([torch.randperm(q * q, generator=generator)[:6] for _ in x])  # 6 distinct a state
    candidates = torch.stack([joint // q, joint % q], -1)
    reference = torch.zeros(len(x), dtype=torch.long)
    settings = {"samples": 3, "truncation": 4, "seed": 9, "reference": reference}
    plain = q_factors(problem, x, candidates, base, **settings)
    memo, first, second = Simulated(), Work(), Work()
    q_factors(problem, x, candidates[:, :3], base, **settings, memo=memo, work=first)
    read = q_factors(problem, x, candidates.flip(1), base, **settings, memo=memo, work=second)
    assert all(torch.equal(a, b.flip(1)) for a, b in zip(plain[:2], read[:2]))
    assert torch.equal(plain.per_sample, read.per_sample.flip(1))
    assert first.q_factors == second.q_factors == 3 * len(x)  # the second call simulates only the new half
