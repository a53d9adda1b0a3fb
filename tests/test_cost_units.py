"""The trainer reads a problem's costs in the problem's own units, and checks its labels.

- `ValueNetwork.calibrate` puts J~'s output at the mean and spread of the first evaluation's
  targets; a network saved before those buffers existed reads as offset 0, scale 1.
- `cost_unit` is a problem's mean stage cost; the distillation reads the Q-factors in it, so the
  same problem in other units (every cost times 100) trains to the same policy.
- `checked_labels` plays the improvement step's rollout against the base before labelling with it,
  and falls back on rollout to the end when the configured one (here with a wild J~) is worse.
"""

from __future__ import annotations


import pytest
import torch
from couriers import Couriers
from omegaconf import OmegaConf

import marl_api
from marl_api.policies.networks import TerminalCost, ValueNetwork
from marl_api.problems import Repair, SpidersAndFlies
from marl_api.training import checkpoint, setup
from marl_api.training.improve import Step, checked_labels, exact_settings
from marl_api.training.load import trained
from marl_api.training.sample import cost_unit

SMOKE = ["trainer=smoke", "trainer.iterations=1", "trainer.gif=false", "progress=false", "eval.episodes=100"]


def test_calibrate_sets_the_output_to_the_targets_mean_and_spread():
    net = ValueNetwork(3, [8])
    features = torch.rand(500, 3)
    targets = 40.0 + 12.0 * torch.randn(500)
    body = net.body(features).squeeze(-1).detach()
    net.calibrate(targets)
    assert float(net.offset) == pytest.approx(float(targets.mean()))
    assert float(net.scale) == pytest.approx(float(targets.std()))
    torch.testing.assert_close(net(features).detach(), net.offset + net.scale * body)
    net.calibrate(torch.full((10,), 3.0))  # no spread: scale 1
    assert float(net.scale) == 1.0 and float(net.offset) == 3.0


def test_a_value_network_saved_without_offset_and_scale_reads_as_before():
    net = ValueNetwork(3, [8])
    old = {key: value for key, value in net.state_dict().items() if key not in ("offset", "scale")}
    loaded = ValueNetwork(3, [8])
    loaded.calibrate(torch.tensor([5.0, 9.0]))
    loaded.load_state_dict(old)
    assert float(loaded.offset) == 0.0 and float(loaded.scale) == 1.0
    x = torch.rand(7, 3)
    torch.testing.assert_close(loaded(x), net.body(x).squeeze(-1))


def test_the_terminal_cost_carries_the_calibration():
    problem = Couriers()
    net = ValueNetwork(problem.num_features, [8])
    net.calibrate(torch.tensor([10.0, 30.0, 20.0]))
    x = problem.initial_states(64, torch.Generator().manual_seed(0))
    with torch.no_grad():
        torch.testing.assert_close(TerminalCost(problem, net)(x), net(problem.features(x)), atol=1e-5, rtol=1e-6)


def test_the_cost_unit_is_the_mean_stage_cost():
    problem = SpidersAndFlies(size=5, spiders=2, flies=2)
    x = problem.initial_states(300, torch.Generator().manual_seed(0))
    x = x[~problem.is_terminal(x)]
    assert cost_unit(problem, problem.base_policy(), x, torch.Generator().manual_seed(1)) == 1.0
    for scale in (0.01, 1.0, 250.0):
        couriers = Couriers(cost=scale)
        y = couriers.initial_states(300, torch.Generator().manual_seed(0))
        assert cost_unit(couriers, couriers.base_policy(), y, torch.Generator().manual_seed(1)) == pytest.approx(scale)


def test_the_same_problem_in_other_units_trains_to_the_same_policy(tmp_path):
    """Every cost times 100: J~'s calibration, the Q-factors in the cost unit, the significance rule
    and the label check are all unit-free, so mu^1 takes the same controls (up to float rounding)."""
    runs, metrics = {}, {}
    for cost in (1.0, 100.0):
        metrics[cost] = marl_api.train(Couriers(cost=cost), tmp_path / str(cost), SMOKE, say=lambda text: None)[0]
        runs[cost] = trained(checkpoint.newest_good(tmp_path / str(cost), say=print)[1])
    assert metrics[100.0]["train"]["cost_unit"] == pytest.approx(100 * metrics[1.0]["train"]["cost_unit"])
    assert metrics[1.0]["train"]["labels"]["used"] == metrics[100.0]["train"]["labels"]["used"]
    problem = Couriers()
    x = problem.initial_states(2000, torch.Generator().manual_seed(3))
    same = (runs[1.0].policy(x) == runs[100.0].policy(x)).all(-1).double().mean()
    assert same >= 0.99
    alone = [metrics[c]["eval"]["policy"]["mean_cost"] for c in (1.0, 100.0)]
    assert alone[1] == pytest.approx(100 * alone[0], rel=0.02)


@pytest.mark.quick
def test_labels_worse_than_the_base_fall_back_on_rollout_to_the_end():
    problem = Couriers()
    base = problem.base_policy()
    wild = ValueNetwork(problem.num_features, [16])
    with torch.no_grad():
        wild.scale.fill_(1000.0)  # J~ of garbage: truncated rollout chases its lowest states
    rollout = OmegaConf.merge(
        OmegaConf.load(setup.CONFIG_DIR / "rollout" / "default.yaml"),
        {"samples": 2, "truncation": 2},
    )
    rollout.pop("defaults", None)
    states = problem.initial_states(40, torch.Generator().manual_seed(0))
    settings = OmegaConf.create({"max_steps": 100, "seed": 0})
    step = Step(problem, base, rollout, TerminalCost(problem, wild), chunk=4096)
    used, report, _ = checked_labels(step, 0.0, states, settings)
    assert (
        report["used"] == 1 and used.terminal_cost is None and used.rollout.truncation == 99
    )  # to the end, or the episodes' limit
    first, last = report["tried"]
    assert first["terminal_cost"] and first["vs_base"]["mean"] > 0
    assert not last["terminal_cost"] and last["vs_base"]["mean"] <= 0
    kept, kept_report, _ = checked_labels(used, 0.0, states, settings)
    assert kept_report["used"] == 0 and len(kept_report["tried"]) == 1 and kept == used


def test_a_discounted_problem_is_simulated_until_its_tail_is_negligible():
    problem = Repair(
        sites=4, edges=[[0, 1], [1, 2], [1, 3], [2, 3]], robots=2, levels=2, deterioration=0.3, discount=0.9
    )
    horizon = exact_settings(problem, OmegaConf.create({"truncation": 5}), 200).truncation
    assert 0.9 ** (horizon + 1) < 1e-3 <= 0.9**horizon
    assert exact_settings(problem, OmegaConf.create({"truncation": 5}), 20).truncation == 19
    assert exact_settings(Couriers(), OmegaConf.create({"truncation": 5}), 200).truncation == 199


def test_the_second_pass_and_the_label_check_are_recorded(tmp_path):
    """`trainer.revisit` adds its states to the iteration's and its own phase; `label_episodes=0`
    skips the check."""
    from train_helpers import TINY, train_in_process

    base = [*TINY, "trainer.iterations=1", "trainer.gif=false"]
    plain = train_in_process(tmp_path / "plain", [*base, "trainer.label_episodes=0"])[0]
    again = train_in_process(tmp_path / "again", [*base, "trainer.revisit=0.5"])[0]
    assert plain["train"]["labels"] is None and "revisit" not in plain["time"]
    assert again["states"] > plain["states"] and "revisit" in again["time"]
    assert again["train"]["labels"]["episodes"] == 60 and again["train"]["labels"]["tried"]
