"""`marl-train` refuses a wrong key, a wrong type or an impossible value before any work, naming
the key; a resumed run refuses overrides that change its problem."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf.errors import OmegaConfBaseException

import torch

from marl_api.training import setup
from marl_api.config.validate import ConfigError
from train_helpers import TINY, compose_train, run_cli, train_in_process

BAD = [  # (override, what the error must name)
    ("trainer.bogus=1", "bogus"),
    ("+surprise=1", "surprise"),
    ("trainer.iterations=abc", "trainer.iterations"),
    ("trainer.iterations=0", "trainer.iterations"),
    ("trainer.states=-5", "trainer.states"),
    ("trainer.exploration=1.5", "trainer.exploration"),
    ("trainer.keep_last=0", "trainer.keep_last"),
    ("trainer.chunk=0", "trainer.chunk"),
    ("trainer.threads=-1", "trainer.threads"),
    ("policy.sharing=everyone", "policy.sharing"),
    ("policy.hidden=[0]", "policy.hidden[0]"),
    ("policy.hidden=[]", "policy.hidden"),
    ("policy.lr=-1", "policy.lr"),
    ("policy.epochs=0", "policy.epochs"),
    ("policy.prefix_exploration=0.5", "policy.prefix_exploration"),
    ("value.samples=0", "value.samples"),
    ("value.truncation=-1", "value.truncation"),
    ("value.batch_size=0", "value.batch_size"),
    ("rollout.samples=0", "rollout.samples"),
    ("rollout.order=[0,0]", "rollout.order"),
    ("rollout.significance=-1", "rollout.significance"),
    ("rollout.significance=nan", "rollout.significance"),
    ("rollout.fallback=anything", "rollout.fallback"),
    ("policy.view=everything", "policy.view"),
    ("trainer.improve_samples=[]", "trainer.improve_samples"),
    ("trainer.improve_samples=[8,0]", "trainer.improve_samples[1]"),
    ("trainer.improve_significance=[]", "trainer.improve_significance"),
    ("policy.loss=hinge", "policy.loss"),
    ("trainer.seed=1180591620717411303424", "trainer.seed"),
    ("eval.seed=-1", "eval.seed"),
    ("name=", "name must be a folder name"),
    ("policy.temperature=0", "policy.temperature"),
    ("policy.lr=inf", "policy.lr"),
    ("value.weight_decay=nan", "value.weight_decay"),
    ("trainer.improve_significance=[0,-0.5]", "trainer.improve_significance[1]"),
    ("trainer.holdout=0", "trainer.holdout"),
    ("trainer.defer_below=[0.5,1.5]", "trainer.defer_below[1]"),
    ("trainer.defer_below=[0.7,0.7]", "trainer.defer_below must not repeat"),
    ("trainer.holdout=0.7", "trainer.holdout"),
    ("eval.episodes=0", "eval.episodes"),
    ("eval.reference=policy", "eval.reference"),
    ("problem.spiders=0", "spiders"),
    ("problem.fly_motion=teleport", "fly_motion"),
]


@pytest.mark.quick
@pytest.mark.parametrize("override, key", BAD, ids=[o for o, _ in BAD])
def test_bad_override_is_refused_naming_the_key(override, key, tmp_path):
    with pytest.raises((ConfigError, ConfigCompositionException, OmegaConfBaseException)) as error:
        cfg = compose_train([override])
        setup.prepare(cfg)
    text = str(error.value) + str(error.value.__cause__ or "")
    assert key in text, text


def test_reformulated_with_an_agent_order_is_refused():
    with pytest.raises(ConfigError, match="rollout.order"):
        setup.prepare(compose_train(["policy=reformulated", "rollout.order=optimized"]))


def test_the_command_refuses_before_any_work(tmp_path):
    done = run_cli(["trainer.iterations=0", "name=bad"], tmp_path)
    assert done.returncode != 0
    assert "marl-train: error: trainer.iterations must be an integer >= 1, got 0" in done.stdout
    assert not (tmp_path / "checkpoints" / "bad" / "config.yaml").exists()


def test_resume_refuses_overrides_that_change_the_problem(tmp_path):
    run_dir = tmp_path / "run"
    train_in_process(run_dir, [*TINY, "trainer.iterations=1", "trainer.gif=false"])
    for override, key in (
        ("problem.spiders=3", "problem.spiders"),
        ("policy.hidden=[8]", "policy.hidden"),
        ("problem=spiders_flies_line", "problem"),
    ):
        with pytest.raises(ConfigError, match=key):
            setup.start(compose_train([f"resume={run_dir}", override]), run_dir, [f"resume={run_dir}", override])
    cfg, _, _, state = setup.start(
        compose_train([f"resume={run_dir}", "trainer.iterations=2"]),
        run_dir,
        [f"resume={run_dir}", "trainer.iterations=2"],
    )
    assert cfg.trainer.iterations == 2 and cfg.problem.size == [4, 4] and state.iteration == 0


def test_held_out_states_are_spread_evenly():
    from marl_api.training.loop import held_out

    fit, held = held_out(100, 0.05)
    assert int(held.sum()) == 5 and torch.equal(fit, ~held)
    assert held.nonzero().squeeze(1).tolist() == [19, 39, 59, 79, 99]
    assert int(held_out(7, 0.05)[1].sum()) == 0


def test_the_improvement_samples_follow_the_schedule():
    from marl_api.training.loop import improvement_settings

    cfg = compose_train(["trainer.improve_samples=[8,16]", "trainer.improve_significance=[0.5,2]", "rollout.samples=4"])
    assert [improvement_settings(cfg, k).samples for k in range(4)] == [8, 16, 16, 16]
    assert [improvement_settings(cfg, k).significance for k in range(3)] == [0.5, 2.0, 2.0]
    assert cfg.rollout.significance == 2.0
    assert improvement_settings(cfg, 0).truncation == cfg.rollout.truncation
