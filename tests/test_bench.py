"""`marl-bench`: `quick=true` runs every suite and writes a complete report whose work
counts are exact. No assertion here is about time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import marl_api
from marl_api.bench import SUITES
from marl_api.bench import pursuit as pursuit_suite
from marl_api.bench import report as bench_report
from marl_api.bench.decision import expected_q_factors
from marl_api.bench.measure import alternating, paired_ratio
from marl_api.bench.report import NOTES_HEADING
from marl_api.cli import bench as bench_cli
from marl_api.cli import bench_schema
from marl_api.config.validate import ConfigError

CONFIG_DIR = Path(marl_api.__file__).parent / "configs"
NOTES = f"{NOTES_HEADING}\n\nHand-written notes that a rewrite keeps.\n"


def compose_bench(*overrides: str):
    bench_schema.register()
    with initialize_config_dir(config_dir=str(CONFIG_DIR.resolve()), version_base="1.3"):
        return compose(config_name="bench", overrides=list(overrides))


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """`marl-bench quick=true` run once, in a subprocess, into a fresh folder with an old report."""
    folder = tmp_path_factory.mktemp("bench")
    (folder / "BENCHMARKS.md").write_text("# Old report\n\nold figures\n\n" + NOTES)
    args = ["quick=true", "threads=1", f"output={folder / 'BENCHMARKS.md'}"]
    done = subprocess.run(
        [sys.executable, "-m", "marl_api.cli.bench", *args], cwd=folder, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((folder / "BENCHMARKS.json").read_text())
    return report, (folder / "BENCHMARKS.md").read_text(), done.stdout, args


def test_quick_sizes_are_picked_and_overrides_win():
    full, quick = compose_bench(), compose_bench("quick=true")
    assert full.bench.simulate.states * full.bench.simulate.samples >= 16384
    assert list(full.bench.decision.agents) == [2, 4, 8, 16, 32] and full.bench.evaluate.episodes == 10_000
    assert quick.bench.simulate.states < full.bench.simulate.states and list(quick.bench.decision.agents) == [2, 4]
    assert compose_bench("quick=true", "bench.evaluate.episodes=7").bench.evaluate.episodes == 7


@pytest.mark.quick
def test_a_bad_suite_or_thread_count_is_refused_with_its_key():
    with pytest.raises(ConfigError, match="suite"):
        bench_cli.suite_names(compose_bench("suite=nope"))
    with pytest.raises(ConfigError, match="threads"):
        bench_cli.set_threads(-1)


def test_alternating_calls_each_in_turn_and_pairs_the_rounds():
    order = []
    calls = {"a": lambda: order.append("a") or 1, "b": lambda: order.append("b") or 2}
    wall, cpu, results = alternating(calls, 3)
    assert order == ["a", "b"] * 4  # one untimed call of each, then three rounds
    assert results == {"a": 1, "b": 2} and len(wall["a"]) == len(cpu["b"]) == 3
    assert paired_ratio("r", [2.0, 6.0], [1.0, 2.0]).values == [2.0, 3.0]
    with pytest.raises(ValueError, match="1 and 2"):
        paired_ratio("r", [1.0], [1.0, 2.0])


def test_the_report_is_complete(quick_run):
    report, markdown, stdout, args = quick_run
    assert report["quick"] is True and report["command"] == " ".join(["marl-bench", *args])
    machine = report["machine"]
    assert machine["cpu"] and machine["cores"] >= 1 and machine["torch"] and machine["torch_threads"] == 1
    assert list(report["suites"]) == list(SUITES)
    assert "pursuit" in SUITES
    for name, suite in report["suites"].items():
        if suite["skipped"]:  # only `pursuit`, only where PettingZoo is not installed
            assert name == "pursuit" and "PettingZoo" in suite["skipped"] and suite["figures"] == []
            assert f"## {name}" in markdown and suite["skipped"] in markdown and suite["skipped"] in stdout
            continue
        assert suite["figures"] and suite["peak_rss_mib"] > 0 and suite["load_average"]
        assert f"## {name}" in markdown
        for figure in suite["figures"]:
            assert figure["repeats"] == len(figure["values"]) >= 1
            assert figure["min"] <= figure["median"] <= figure["max"]
            assert figure["name"] in markdown and figure["name"][:40] in stdout
        assert all(suite["checks"].values()), suite["checks"]
        assert suite["targets"] == []  # quick mode checks no target
    assert report["command"] in markdown and machine["cpu"] in markdown


def test_the_hand_written_notes_are_kept(quick_run):
    _, markdown, _, _ = quick_run
    assert markdown.endswith(NOTES) and "old figures" not in markdown


def test_the_notes_start_at_their_heading_not_at_a_mention_of_it(tmp_path):
    path = tmp_path / "BENCHMARKS.md"
    path.write_text(
        f"# Benchmarks\n\nA target not met is explained under `{NOTES_HEADING}` below.\n\n"
        f"## simulate\n\nfigures\n\n" + NOTES
    )
    assert bench_report.kept_notes(path) == NOTES


def test_simulate_counts_agent_steps_exactly(quick_run):
    suite = quick_run[0]["suites"]["simulate"]
    figures = {figure["name"]: figure for figure in suite["figures"]}
    engine, reference = figures["engine: agent-steps/s"], figures["plain-Python reference: agent-steps/s"]
    settings = suite["settings"]
    assert settings["reference_states"] >= settings["states"]  # quick: the reference runs every trajectory
    assert (
        engine["work"]["trajectories"] == reference["work"]["trajectories"] == settings["states"] * settings["samples"]
    )
    assert engine["work"]["agent_steps"] == reference["work"]["agent_steps"] > 0
    assert engine["work"]["agent_steps"] % settings["spiders"] == 0
    ratio = figures["engine / reference, round by round"]["values"]
    assert ratio == pytest.approx([a / b for a, b in zip(engine["values"], reference["values"])])


def test_decision_counts_q_factors_exactly(quick_run):
    suite = quick_run[0]["suites"]["decision"]
    seen = set()
    for figure in suite["figures"]:
        kind, m = figure["name"].split(":")[0].split(", m=")
        assert figure["work"]["q_factors"] == expected_q_factors(kind, int(m), 5)
        seen.add((kind, int(m)))
    agents = suite["settings"]["agents"]
    assert {(kind, m) for kind in ("multiagent", "optimized") for m in agents} <= seen
    assert expected_q_factors("multiagent", 32, 5) == 129 and expected_q_factors("optimized", 32, 5) == 2113
    assert expected_q_factors("standard", 4, 5) == 625


def test_evaluate_and_memory_count_q_factors_exactly(quick_run):
    suites = quick_run[0]["suites"]
    evaluate = suites["evaluate"]
    work = evaluate["figures"][1]["work"]
    m = evaluate["settings"]["spiders"]
    assert work["q_factors"] == (m * 4 + 1) * work["decisions"] > 0
    memory = suites["memory"]
    settings = memory["settings"]
    work = [settings["work"][-1]] * len(settings["max_batch"]) + settings["work"]
    assert len(memory["figures"]) == len(work)
    for figure, (candidates, samples) in zip(memory["figures"], work):
        assert figure["work"]["q_factors"] == settings["states"] * candidates
        assert figure["work"]["trajectories"] == settings["states"] * candidates * samples


def test_pursuit_counts_agent_steps_exactly(quick_run):
    suite = quick_run[0]["suites"]["pursuit"]
    if suite["skipped"]:
        pytest.skip(suite["skipped"])
    settings = suite["settings"]
    figures = {figure["name"]: figure for figure in suite["figures"]}
    model, env = figures["model: agent-steps/s"]["work"], figures["PettingZoo step: agent-steps/s"]["work"]
    n = settings["n_pursuers"]
    assert env["agent_steps"] == settings["env_steps"] * n
    assert 0 < model["agent_steps"] <= settings["batch"] * settings["model_steps"] * n
    assert model["agent_steps"] % n == 0
    ratio = figures["model / PettingZoo, per wall second"]
    model_rates, env_rates = (
        figures[name]["values"] for name in ("model: agent-steps/s", "PettingZoo step: agent-steps/s")
    )
    assert ratio["repeats"] == settings["repeats"]  # each repeat's ratio is of that repeat's two rates
    assert ratio["values"] == pytest.approx([a / b for a, b in zip(model_rates, env_rates)])


def test_pursuit_without_pettingzoo_is_a_skipped_suite_with_a_note(monkeypatch):
    monkeypatch.setattr(pursuit_suite, "_pettingzoo_missing", lambda: pursuit_suite.MISSING)
    result = pursuit_suite.run(
        OmegaConf.to_object(compose_bench().bench.pursuit), quick=False, device=torch.device("cpu")
    )
    assert result.skipped == pursuit_suite.MISSING and "not installed" in result.skipped
    assert result.figures == [] and result.targets == [] and result.checks == {}
    assert result.to_json()["skipped"] == result.skipped
    assert f"skipped pursuit: {result.skipped}" in bench_report.table([result])
    markdown = bench_report.markdown(
        [result],
        {
            "cpu": "x",
            "cores": 1,
            "torch": "t",
            "torch_threads": 1,
            "omp_wait_policy": "p",
            "python": "3",
            "platform": "p",
        },
        "marl-bench suite=pursuit",
        "now",
        quick=False,
    )
    assert "## pursuit" in markdown and result.skipped in markdown and "| figure |" not in markdown


def test_the_network_suite_times_each_call_and_both_rollout_bases_at_equal_work(quick_run):
    suite = quick_run[0]["suites"]["network"]
    names = [figure["name"] for figure in suite["figures"]]
    for call in ("heuristic mu^0(x)", "problem.step", "policy_features(x)", "the agents' MLPs", "NetworkPolicy(x)"):
        assert any(name.startswith(call) for name in names), (call, names)
    rollouts = [figure for figure in suite["figures"] if figure["name"].startswith("multiagent rollout")]
    assert len(rollouts) == 2 and rollouts[0]["work"]["q_factors"] == rollouts[1]["work"]["q_factors"] > 0
    mlps = next(figure for figure in suite["figures"] if figure["name"].startswith("the agents' MLPs"))
    assert mlps["work"]["gflop"] > 0
    figures = {figure["name"].split(",")[0]: figure for figure in suite["figures"]}
    policy, step = figures["NetworkPolicy(x)"]["values"], figures["problem.step(x"]["values"]
    assert figures["NetworkPolicy / problem.step"]["values"] == pytest.approx([a / b for a, b in zip(policy, step)])
    least = figures["rollout"]["work"]  # the bound counts the base's calls: every stage after a trajectory's first
    work = rollouts[1]["work"]
    assert (
        least["base_calls"] == work["agent_steps"] // least["agents"] - work["q_factors"] * suite["settings"]["samples"]
    )
    assert 0 < least["base_calls"] < work["agent_steps"]
