"""The trainer's defaults on every problem: one row a problem, trained with the default algorithm
settings and a preset of sizes only (states, trajectories, iterations, evaluation episodes).

For each row: train (`marl-train problem=<p> <sizes>`, or `marl_api.train` for a problem that is
not shipped), then report from the run folder
- the heuristic mu^0 and the final network alone on the trainer's policy episodes (paired, with
  the 95% interval of the difference and the share of episodes finished);
- multiagent rollout of the heuristic as the trainer's improvement step ran it at iteration 0 (the
  label check's try that labelled the states) and J~_0's held-out explained variance;
- multiagent rollout on the final network (the run's rollout settings, its J~ as terminal cost) on
  the evaluation episodes, paired with the heuristic;
- the optimum J* from exact value iteration where the instance is small enough;
- the wall time of the training.

    .venv/bin/python scripts/defaults_table.py [--rows line,repair,...] [--out /tmp/defaults]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

import marl_api
from marl_api import exact
from marl_api.evaluation import evaluate
from marl_api.rollout import MultiagentRollout
from marl_api.training import checkpoint
from marl_api.training.load import trained

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the held-out couriers problem

SMALL = ["trainer.iterations=3", "trainer.states=20000", "trainer.trajectories=4000", "trainer.policy_episodes=20000"]

# key: (the table's name, how it is trained, the sizes preset, whether exact DP gives J*)
ROWS = {
    "grid": ("grid (the default)", "problem=spiders_flies_grid", [], False),
    "line": ("line, Fig. 5 start", "problem=spiders_flies_line", SMALL, True),
    "line_random": (
        "line, random placements",
        "problem=spiders_flies_line problem.spider_start=null problem.fly_start=null",
        SMALL,
        True,
    ),
    "stationary": ("stationary flies, moves cost", "problem=spiders_flies_stationary", [], False),
    "ex3": ("team game, Example 3", "problem=team_game_ex3", SMALL, True),
    "ex5": ("team game, Example 5", "problem=team_game_ex5", SMALL, True),
    # exact multiagent PI itself is 3.3% above J* after 3 iterations and 0.2% after 6; the evaluation
    # of the rollout controllers over 200 stages that never end is the run's cost
    "repair": (
        "repair, 4 sites",
        "problem=repair_small",
        ["trainer.iterations=6", *SMALL[1:], "eval.episodes=200"],
        True,
    ),
    "scale": (
        "grid at scale (20x20, 10 spiders, 30 flies)",
        "problem=spiders_flies_grid problem.size=[20,20] problem.spiders=10 problem.flies=30",
        ["trainer.iterations=1", "trainer.states=20000"],
        False,
    ),
    "pursuit": ("pursuit", "+experiment=pursuit", [], False),
    "pickers": ("pickers (the guide's problem)", "python:pickers.Pickers", SMALL, True),
    "couriers": ("couriers (not shipped)", "python:couriers.Couriers", SMALL, False),
}


def guide_problem(out: Path) -> None:
    """The guide's `pickers.py` (the first Python block of docs/extending.md), importable from `out`."""
    text = (Path(__file__).resolve().parent.parent / "docs" / "extending.md").read_text()
    (out / "pickers.py").write_text(text.split("```python\n", 1)[1].split("```", 1)[0])
    sys.path.insert(0, str(out))


def train(name: str, how: str, sizes: list[str], out: Path) -> tuple[Path, float, str]:
    """Train one row into `out/<slug>`; `(run folder, seconds, command)`."""
    slug = name
    folder = out / slug
    common = ["trainer.gif=false", "progress=false"]
    clock = time.perf_counter()
    if how.startswith("python:"):
        module, _, cls = how[len("python:") :].partition(".")
        problem = getattr(__import__(module), cls)()
        marl_api.train(problem, folder, sizes + common, say=lambda text: None)
        command = f"marl_api.train({type(problem).__name__}(), folder, {sizes})"
    else:
        args = [*how.split(), *sizes, f"name={slug}", *common]
        subprocess.run([Path(sys.executable).with_name("marl-train"), *args], cwd=out, check=True, capture_output=True)
        folder = out / "checkpoints" / slug
        command = "marl-train " + " ".join([*how.split(), *sizes])
    return folder, time.perf_counter() - clock, command


def interval(d: dict) -> str:
    return f"{d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]"


def report(name: str, folder: Path, seconds: float, command: str, optimum: bool) -> str:
    saved = checkpoint.newest_good(folder, say=print)[1]
    run = trained(saved)
    cfg, metrics = saved["config"], saved["metrics"]
    problem, heuristic, policy = run.problem, run.heuristic, run.policy
    first = metrics[0]["train"]
    labels = first["labels"]["tried"][first["labels"]["used"]]
    explained = first["value_held_out"]["explained_variance"]
    generator = torch.Generator().manual_seed(cfg["eval"]["seed"])
    episodes = problem.initial_states(cfg["trainer"]["policy_episodes"], generator)
    alone = evaluate(
        problem, {"base": heuristic, "policy": policy}, episodes, cfg["eval"]["max_steps"], cfg["eval"]["seed"]
    )
    r = cfg["rollout"]
    on_it = MultiagentRollout(
        problem,
        policy,
        samples=r["samples"],
        truncation=r["truncation"],
        terminal_cost=run.terminal_cost,
        significance=r["significance"],
    )
    starts = problem.initial_states(cfg["eval"]["episodes"], torch.Generator().manual_seed(cfg["eval"]["seed"]))
    online = evaluate(
        problem, {"base": heuristic, "on_it": on_it}, starts, cfg["eval"]["max_steps"], cfg["eval"]["seed"]
    )
    star = "-"
    if optimum:
        x = problem.initial_states(4096, torch.Generator().manual_seed(0))
        model = exact.TabularModel.from_problem(problem, torch.unique(x, dim=0))
        j_star = float(exact.value_iteration(model).J[model.index_of(x)].mean())
        network = float(exact.evaluate_policy(model, policy)[model.index_of(x)].mean())
        gap = f"{(network - j_star) / abs(j_star):+.1%}" if j_star else f"{network - j_star:+.3f}"
        star = f"{j_star:.3f} (network exactly {network:.3f}, {gap})"
    p, h = alone["policy"], alone["base"]
    diff = p.to_json()["paired_diff"]
    return (
        f"| {name} | {h.mean:.3f} | {labels['mean_cost']:.3f} ({interval(labels['vs_base'])}; EV {explained:.2f}) | "
        f"{p.mean:.3f} ({interval(diff)}; finished {p.terminated:.4f}) | {online['on_it'].mean:.3f} "
        f"({interval(online['on_it'].to_json()['paired_diff'])}) | {star} | `{command}` | {seconds / 60:.1f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--rows", default=",".join(ROWS), help="comma-separated row keys (default: all): " + ",".join(ROWS)
    )
    parser.add_argument("--out", type=Path, default=Path("/tmp/defaults"))
    parser.add_argument("--reuse", action="store_true", help="report on run folders already trained")
    args = parser.parse_args()
    torch.set_num_threads(
        1
    )  # as the trainer (trainer.threads=1): the report's evaluations beside a run stay on one core
    args.out.mkdir(parents=True, exist_ok=True)
    print(
        "| problem | heuristic | multiagent rollout of it in the trainer | network alone (vs heuristic) "
        "| multiagent rollout on it | J* | command | minutes |"
    )
    print("|---|---|---|---|---|---|---|---|")
    times = args.out / "times.json"
    known = json.loads(times.read_text()) if times.exists() else {}
    guide_problem(args.out)
    for key in args.rows.split(","):
        name, how, sizes, optimum = ROWS[key]
        if args.reuse and key in known:
            folder, seconds, command = Path(known[key][0]), known[key][1], known[key][2]
        else:
            folder, seconds, command = train(key, how, sizes, args.out)
            known[key] = [str(folder), seconds, command]
            times.write_text(json.dumps(known))
        print(report(name, folder, seconds, command, optimum), flush=True)


if __name__ == "__main__":
    main()
