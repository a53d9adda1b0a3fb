"""`marl-train trainer=smoke`: a complete two-iteration run on a tiny grid and everything it writes."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from omegaconf import OmegaConf

from marl_api.evaluation import EvaluationReport, evaluate
from marl_api.training import checkpoint, loop, outputs
from marl_api.training.load import trained
from train_helpers import TINY, compose_train, metrics, run_cli, train_in_process

CONTROLLERS = {"base", "base_multiagent", "policy", "autonomous", "autonomous_base"}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("smoke")
    done = run_cli([*TINY, "name=smoke", "trainer.keep_better=false"], cwd)  # mu^1 the base of iteration 1
    assert done.returncode == 0, done.stdout
    return cwd / "checkpoints" / "smoke", done.stdout


def test_smoke_run_writes_checkpoints_metrics_and_figures(smoke_run):
    run_dir, out = smoke_run
    assert (run_dir / "latest").read_text().strip() == "iter_0001.pt"
    saved = checkpoint.load(run_dir / "iter_0001.pt")  # weights_only=True
    assert saved["iteration"] == 1 and saved["config"]["problem"]["size"] == [4, 4]
    assert saved["versions"]["torch"] == str(torch.__version__)
    assert set(saved["networks"]) == {"policy", "value", "base"} and saved["networks"]["base"] is not None
    entries = metrics(run_dir)
    assert [e["iteration"] for e in entries] == [0, 1]
    assert set(entries[0]["eval"]) == CONTROLLERS and set(entries[1]["eval"]) == CONTROLLERS | {"heuristic"}
    assert entries[0]["eval"]["base"]["mean_cost"] > 0 and len(entries[0]["train"]["policy_accuracy"]) == 2
    assert entries == saved["metrics"]
    assert (run_dir / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert (run_dir / "episode.gif").read_bytes()[:3] == b"GIF"
    assert "iteration 1" in out and "autonomous - autonomous_base" in out
    assert "\r" not in out  # no progress bars when the output is not a terminal


def test_smoke_run_records_why_an_iteration_improved(smoke_run):
    run_dir, out = smoke_run
    for entry in metrics(run_dir):
        train = entry["train"]
        assert entry["held_out"] == int(entry["states"] * 0.05) > 0
        assert train["value_held_out"]["mse"] >= 0 and train["value_held_out"]["explained_variance"] <= 1
        improvement = train["improvement"]
        assert improvement["minimisations"] == entry["states"] * 2  # every sampled state, both agents
        assert 0 <= improvement["significant"] <= improvement["departures"] <= 1
        assert (
            all(0 <= a <= 1 for a in train["policy_held_out_accuracy"]) and len(train["policy_held_out_accuracy"]) == 2
        )
        assert set(train["held_out_departures"]) == {"labels", "policy", "right", "found"}
        assert all(v is None or 0 <= v <= 1 for v in train["held_out_departures"].values())
        assert set(entry["time"]) == {
            "sample",
            "value",
            "labels",
            "improve",
            "distil",
            "rule",
            "defer",
            "eval",
            "policies",
        }
        rule = train["label_rule"]  # the default's two rules, each network on the label episodes
        assert [t["significance"] for t in rule["tried"]] == [0.0, 2.0] and rule["chosen"] in (0, 1)
        assert rule["episodes"] == entry_label_episodes(run_dir)
        deferral = train["deferral"]  # mu^(k+1) alone never deferring and deferring below each threshold
        assert [t["confidence"] for t in deferral["tried"]] == [0.0, 0.5, 0.7, 0.9]
        assert deferral["chosen"] in (0.0, 0.5, 0.7, 0.9) and deferral["episodes"] == entry["policies"]["episodes"]
        diff = entry["eval"]["autonomous"]["paired_diff_vs_base_multiagent"]
        assert diff["ci95"][0] <= diff["mean"] <= diff["ci95"][1]
    assert "held-out mse" in out and "seconds: sample" in out and "autonomous - base_multiagent" in out
    assert "label rule: the networks alone on" in out and "deferral to the heuristic, mu^(k+1) alone on" in out


def entry_label_episodes(run_dir) -> int:
    return checkpoint.load(run_dir / "iter_0001.pt")["config"]["trainer"]["label_episodes"]


def test_smoke_run_compares_the_policies_alone_on_more_episodes(smoke_run):
    """`policies`: mu^k and mu^{k+1} alone on `trainer.policy_episodes` paired episodes, equal to an
    evaluation of the checkpoint's policies on episodes drawn with `eval.seed`."""
    run_dir, out = smoke_run
    saved = checkpoint.load(run_dir / "iter_0001.pt")
    run = trained(saved)
    cfg = saved["config"]
    episodes = cfg["trainer"]["policy_episodes"]
    assert episodes > cfg["eval"]["episodes"]
    entry = metrics(run_dir)[1]
    assert entry["policies"]["episodes"] == episodes
    assert set(entry["policies"]["controllers"]) == {"base", "policy", "heuristic"}
    initial = run.problem.initial_states(episodes, torch.Generator().manual_seed(cfg["eval"]["seed"]))
    report = evaluate(
        run.problem,
        {"base": run.base, "policy": run.policy},
        initial,
        max_steps=cfg["eval"]["max_steps"],
        seed=cfg["eval"]["seed"],
        reference="base",
    )
    step = entry["policies"]["controllers"]["policy"]["paired_diff"]
    assert step["mean"] == pytest.approx(report["policy"].paired_diff.mean, abs=1e-12)
    assert entry["policies"]["controllers"]["base"]["mean_cost"] == pytest.approx(report["base"].mean, abs=1e-12)
    assert step["ci95"][0] < step["mean"] < step["ci95"][1]
    assert f"the policies alone on {episodes} paired episodes" in out


def test_smoke_run_tensorboard_tags(smoke_run):
    run_dir, _ = smoke_run
    events = EventAccumulator(str(run_dir / "tensorboard")).Reload()
    tags = set(events.Tags()["scalars"])
    expected = {f"eval/{name}/mean_cost" for name in CONTROLLERS} | {
        "train/value_loss",
        "train/policy_loss",
        "train/cost_unit",
        "train/labels/vs_base",
        "train/labels/fallback",
        "train/policy_accuracy/agent_0",
        "train/policy_accuracy/agent_1",
        "work/q_factors",
        "work/agent_steps",
        "time/sample_s",
        "time/value_s",
        "time/labels_s",
        "time/improve_s",
        "time/distil_s",
        "time/eval_s",
        "time/policies_s",
        "train/value_held_out/mse",
        "train/value_held_out/explained_variance",
        "train/improvement/departures",
        "train/improvement/significant",
        "train/policy_held_out_accuracy/agent_0",
        "train/policy_held_out_accuracy/agent_1",
        "policies/base/mean_cost",
        "policies/policy/mean_cost",
        "policies/step",
    }
    assert expected <= tags
    assert [e.step for e in events.Scalars("train/value_loss")] == [0, 1]
    assert "config" in events.Tags()["tensors"] or "config/text_summary" in events.Tags()["tensors"]


def test_rollout_every_leaves_out_only_the_rollouts_evaluation(tmp_path):
    """`trainer.rollout_every=2` over 2 iterations: iteration 0 evaluates mu^0 and mu^1 alone, the
    last all the controllers; everything else is the run of `rollout_every=1`, bit for bit."""
    common = [*TINY, "trainer.gif=false", "trainer.iterations=2"]
    every = [outputs.without_timing(e) for e in train_in_process(tmp_path / "every", common)]
    run = train_in_process(tmp_path / "sparse", [*common, "trainer.rollout_every=2"])
    sparse = [outputs.without_timing(e) for e in run]
    assert set(sparse[0]["eval"]) == {"base", "policy"} and set(sparse[1]["eval"]) == set(every[1]["eval"])
    for name in ("base", "policy"):
        assert sparse[0]["eval"][name] == every[0]["eval"][name]
    for key in ("train", "policies", "work"):
        assert [e[key] for e in sparse] == [e[key] for e in every]
    assert sparse[1]["eval"] == every[1]["eval"]
    table = outputs.iteration_table(run[0])
    assert "rollout controllers: not evaluated at this iteration" in table and "autonomous" not in table


def test_the_evaluation_reads_the_label_checks_rollout_instead_of_playing_it_again(tmp_path, monkeypatch):
    """The tiny run's improvement step samples as the evaluation does, so the label check plays the
    evaluation's multiagent rollout of mu^k on all its episodes: the evaluation reads that result,
    and every metric is the one of a run that plays it again, bit for bit. With other samples, or
    on fewer episodes, nothing is read."""
    common = [*TINY, "trainer.gif=false", "trainer.iterations=2"]
    real, read = loop.replayed, []
    monkeypatch.setattr(loop, "replayed", lambda *args: read.append(real(*args)) or read[-1])
    reused = [outputs.without_timing(e) for e in train_in_process(tmp_path / "read", common)]
    assert [set(known) for known in read] == [{"base_multiagent"}] * 2
    monkeypatch.setattr(loop, "replayed", lambda *args: {})
    assert reused == [outputs.without_timing(e) for e in train_in_process(tmp_path / "again", common)]
    cfg = compose_train(common)
    played = EvaluationReport({"labels": None}, cfg.eval.episodes, cfg.eval.seed, cfg.eval.max_steps, "base")
    assert real(cfg, SimpleNamespace(rollout=loop.improvement_settings(cfg, 0)), played, cfg.eval.episodes)
    other = SimpleNamespace(rollout=OmegaConf.merge(cfg.rollout, {"samples": cfg.rollout.samples + 1}))
    assert real(cfg, other, played, cfg.eval.episodes) == {}
    assert real(cfg, SimpleNamespace(rollout=cfg.rollout), played, cfg.eval.episodes + 1) == {}


def test_cfg_job_prints_the_composed_config(tmp_path):
    done = run_cli(["problem=spiders_flies_small", "trainer=smoke", "--cfg", "job"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert "trainer:" in done.stdout and "iterations: 2" in done.stdout and "policy:" in done.stdout
    assert not (tmp_path / "checkpoints").exists()


def test_sweep_runs_one_folder_a_job(tmp_path):
    done = run_cli(["-m", *TINY, "trainer.iterations=1", "trainer.gif=false", "trainer.seed=0,1"], tmp_path)
    assert done.returncode == 0, done.stdout
    jobs = sorted((tmp_path / "checkpoints" / "multirun").glob("*/*/metrics.jsonl"))
    assert len(jobs) == 2
    seeds = [json.loads(p.read_text().splitlines()[0])["eval"]["policy"]["mean_cost"] for p in jobs]
    assert all(s > 0 for s in seeds)
