"""The learning curve of one or more `marl-train` runs as a Markdown table, from their
`metrics.jsonl` (a run of an earlier version too: its controller names are read as this version's,
`marl_api.catalogue.renamed_metrics`): per iteration k the base mu^k (`base`), its multiagent
rollout (`base_multiagent`), the distilled mu^{k+1} with
its paired difference to mu^k (and the same difference of the policies alone on the run's
`trainer.policy_episodes` episodes, with their number; blank for runs without them), autonomous
rollout with the learned signaling policy and its paired differences to autonomous rollout with
the base as signaling policy and to multiagent rollout, each with its 95% interval (blank at an
iteration that did not evaluate the rollouts, `trainer.rollout_every`), and the iteration's seconds.

    .venv/bin/python scripts/iteration_table.py checkpoints/default [checkpoints/seed1 ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from marl_api.catalogue import renamed_metrics


def interval(r: dict) -> str:
    return f"{r['mean_cost']:.3f} [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]"


def difference(d: dict) -> str:
    return f"{d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders")
    args = parser.parse_args()
    print(
        "| run | k | mu^k | base_multiagent | mu^{k+1} | mu^{k+1} - mu^k | mu^{k+1} - mu^k, policies alone "
        "| autonomous | - autonomous_base | - base_multiagent | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        for line in (run / "metrics.jsonl").read_text().splitlines():
            e = renamed_metrics(json.loads(line))
            ev = e["eval"]
            auto = ev.get("autonomous")  # none at an iteration without the rollouts (trainer.rollout_every)
            rollouts = (
                [interval(ev["base_multiagent"]), interval(auto)]
                + [difference(auto[f"paired_diff_vs_{r}"]) for r in ("autonomous_base", "base_multiagent")]
                if auto
                else ["", "", "", ""]
            )
            policies = e.get("policies")
            step = (
                f"{difference(policies['controllers']['policy']['paired_diff'])} ({policies['episodes']})"
                if policies
                else ""
            )
            print(
                f"| {run.name} | {e['iteration']} | {interval(ev['base'])} | {rollouts[0]} "
                f"| {interval(ev['policy'])} | {difference(ev['policy']['paired_diff'])} | {step} | {rollouts[1]} "
                f"| {rollouts[2]} | {rollouts[3]} | {sum(e['time'].values()):.0f} |"
            )


if __name__ == "__main__":
    main()
