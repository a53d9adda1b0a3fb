"""An iteration whose distilled mu^{k+1} is not better than mu^k on the policy episodes does not
become the next base: the trainer keeps mu^k and says so, so a run's final policy is never worse
than the heuristic, even when distillation fails outright."""

from __future__ import annotations

import copy

import torch

from marl_api.problems import SpidersAndFlies
from marl_api.training import checkpoint, loop, outputs, state
from marl_api.training.load import trained
from train_helpers import TINY, compose_train, train_in_process

# no deferral: a network that defers to the heuristic wherever it is unsure would play the
# heuristic here, and the rule under test is the keep rule's (deferral: tests/test_deferral.py)
RUN = [*TINY, "trainer.iterations=2", "trainer.gif=false", "trainer.defer_below=[]"]


def sabotaged_distil(*args, **kwargs):
    """Distillation that fails: the network's weights all zero, so every agent takes its first
    allowed control (stay, on the grid) and no fly is ever caught."""
    network = args[0]
    loss = real_distil(*args, **kwargs)
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.zero_()
    return loss


real_distil = loop.distil


def test_a_failed_distillation_never_becomes_the_base(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(loop, "distil", sabotaged_distil)
    run_dir = tmp_path / "run"
    with caplog.at_level("WARNING", logger="marl_api.training.loop"):
        entries = train_in_process(run_dir, RUN)
    assert [e["policies"]["kept"] for e in entries] == ["base", "base"]
    for entry in entries:  # the sabotaged mu^{k+1} is far worse than the heuristic, and was seen to be
        assert entry["policies"]["controllers"]["policy"]["paired_diff"]["ci95"][0] > 0
    # iteration 1's base is still the heuristic: the same cost on the same evaluation episodes
    assert entries[1]["eval"]["base"]["mean_cost"] == entries[0]["eval"]["base"]["mean_cost"]
    assert sum("mu^k stays the base policy" in r.getMessage() for r in caplog.records) == 2
    assert "mu^(k+1) costs more or finishes fewer: mu^k stays the base" in outputs.iteration_table(entries[1])
    saved = checkpoint.load(run_dir / "iter_0001.pt")
    assert saved["networks"]["base"] is None
    run = trained(saved)
    assert run.policy is run.heuristic  # the run's final policy is the heuristic, not the failed network


def test_a_step_that_is_not_better_restores_the_base_networks_weights():
    problem = SpidersAndFlies(size=(4, 4), spiders=2, flies=2)
    cfg = compose_train(RUN)
    s = state.fresh(problem, cfg)
    s.base = copy.deepcopy(s.policy)
    with torch.no_grad():
        for parameter in s.policy.parameters():
            parameter.add_(1.0)
    changed = copy.deepcopy(s.policy.state_dict())

    def policies(upper, finished=1.0, fewer=None):
        step = {"mean": upper - 0.1, "ci95": [upper - 0.2, upper]}
        fewer = fewer or [0.0, 0.0]  # the 95% interval of the paired difference in episodes finished
        policy = {"paired_diff": step, "terminated": finished, "finished_diff": {"mean": sum(fewer) / 2, "ci95": fewer}}
        return {"episodes": 100, "controllers": {"base": {"terminated": 1.0}, "policy": policy}}

    def kept(upper, finished=1.0, fewer=None, discount=1.0):
        return loop.keep_the_better(s, policies(upper, finished, fewer), 1, discount)

    assert kept(0.1) == "policy"  # the mean step is exactly 0: taken
    assert all(torch.equal(a, b) for a, b in zip(s.policy.state_dict().values(), changed.values()))
    assert kept(0.05, finished=0.99) == "base"  # cheaper on average, some never finish
    assert all(torch.equal(a, b) for a, b in zip(s.policy.state_dict().values(), s.base.state_dict().values()))
    s.policy.load_state_dict(changed)
    assert kept(-0.01, finished=0.99) == "policy"  # clearly cheaper even so
    assert all(torch.equal(a, b) for a, b in zip(s.policy.state_dict().values(), changed.values()))
    assert kept(-0.01, finished=0.99, fewer=[-0.02, 0.001]) == "policy"  # fewer finished, within the noise
    # clearly cheaper, but clearly fewer finished: on a shortest path problem that is refused
    assert kept(-0.01, finished=0.99, fewer=[-0.02, -0.001]) == "base"
    assert all(torch.equal(a, b) for a, b in zip(s.policy.state_dict().values(), s.base.state_dict().values()))
    s.policy.load_state_dict(changed)
    assert kept(-0.01, finished=0.99, fewer=[-0.02, -0.001], discount=0.9) == "policy"  # discounted: the cost decides
    assert kept(0.11) == "base"
    assert all(torch.equal(a, b) for a, b in zip(s.policy.state_dict().values(), s.base.state_dict().values()))


def test_an_export_of_a_run_that_kept_the_heuristic_signals_with_it(tmp_path, monkeypatch):
    import marl_api
    from marl_api.backends.exported import load_export

    monkeypatch.setattr(loop, "distil", sabotaged_distil)
    train_in_process(tmp_path / "run", [*TINY, "trainer.iterations=1", "trainer.gif=false", "trainer.defer_below=[]"])
    marl_api.export(tmp_path / "run", tmp_path / "export")
    exported = load_export(tmp_path / "export")
    assert exported.metadata["signaling_policy"] == "heuristic"
    x = exported.problem.initial_states(32, torch.Generator().manual_seed(0))
    assert torch.equal(exported.signaling_policy(x), exported.problem.base_policy()(x))
