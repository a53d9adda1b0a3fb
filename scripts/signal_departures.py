"""How well a checkpoint's mu^{k+1} stands for the rollout controls of mu^k, the role a signaling
policy plays in autonomous rollout (eq. 24): at states of mu^k's trajectories, multiagent rollout
of mu^k with the given rollout settings and J~_k as terminal cost (as autonomous rollout computes
it on line), then where its controls depart from mu^k's and where mu^{k+1}'s do
(`marl_api.training.distil.departures`), with each policy's agreement with the rollout controls.

    .venv/bin/python scripts/signal_departures.py checkpoints/pursuit_30/iter_0002.pt \
        [--states 400] [--samples 4] [--significance 2] [--seed 123]

mu^k, as its own signal, is right wherever the rollout keeps its control; mu^{k+1} is the better
signal only if most of its departures are the rollout's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from omegaconf import OmegaConf

from marl_api.policies.networks import policy_features
from marl_api.rollout.qfactors import Work
from marl_api.training import checkpoint
from marl_api.training.distil import accuracy, departures
from marl_api.training.improve import Step, multiagent_controls
from marl_api.training.load import trained
from marl_api.training.sample import sample_states


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path, help="a checkpoint file")
    parser.add_argument("--states", type=int, default=400, help="states sampled from mu^k's trajectories")
    parser.add_argument("--samples", type=int, default=4, help="the rollout's samples a Q-factor")
    parser.add_argument("--significance", type=float, default=2.0, help="the rollout's significance rule")
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    saved = checkpoint.load(args.checkpoint)
    run, cfg = trained(saved), OmegaConf.create(saved["config"])
    generator = torch.Generator().manual_seed(args.seed)
    t = cfg.trainer
    x = sample_states(run.problem, run.base, args.states, t.trajectories, t.horizon, t.exploration, generator)
    x = x[torch.randperm(len(x), generator=generator)[: args.states]]
    rollout = OmegaConf.merge(cfg.rollout, {"samples": args.samples, "significance": args.significance})
    step = Step(run.problem, run.base, rollout, run.terminal_cost, t.chunk)
    [(controls, _)] = multiagent_controls(step, x, generator, [Work()])
    features = policy_features(run.problem, x, **run.policy_net.inputs)
    mask = run.problem.control_mask(x)
    base = run.base(x)
    report = {
        "checkpoint": str(args.checkpoint),
        "iteration": saved["iteration"],
        "states": len(x),
        "samples": args.samples,
        "significance": args.significance,
        "agreement": {
            "base": (controls == base).double().mean(0).tolist(),
            "policy": accuracy(run.policy_net, features, mask, controls, controls),
        },
        "departures": departures(run.policy_net, features, mask, controls, controls, base),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
