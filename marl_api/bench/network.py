"""Suite `network`: a policy network as the base policy (Section IV-D), call by call, and one
multiagent rollout batch (eq. 8) on it against the same batch on the problem's heuristic.

The problem and networks are the trainer's (`configs/<config>.yaml`): with `checkpoint` null, the
policy network is distilled from the heuristic for `distil_epochs` on states of the heuristic's
trajectories (seconds), so that it plays as the heuristic does and the two rollout batches do the
same work; with a checkpoint, its mu^{k+1} (and J~_k). The states are `states` states of the
heuristic's trajectories. Per call, in ms, the calls in turn in each of `repeats` rounds
(`alternating`): the heuristic mu^0(x), one `problem.step` with its controls, `policy_features`,
the agents' MLPs alone (and their GFLOP/s: two flops a weight a row), `NetworkPolicy(x)`, and a
square float32 matrix product, the rate this machine's matrix kernels reach on the bench's
threads. Then multiagent rollout at the first `rollout_states` states, `samples` samples, truncation
`truncation`, terminal cost J~, on either base in turn, with the agent-steps of each.
Targets: `NetworkPolicy` within `target_policy_ratio` times the step, the rollout batch on the
network within `target_rollout_ratio` times the heuristic's (both ratios round by round), the
MLPs at least `target_gflops` GFLOP/s. Beside the two ratios, the least each could be with
these networks: the MLPs' flops at the matrix product's rate and everything else free (for the
rollout, at every stage after a trajectory's first, in place of the heuristic's call).
"""

from __future__ import annotations

import statistics
from dataclasses import asdict

import torch
from omegaconf import OmegaConf

from marl_api.bench.decision import expected_q_factors
from marl_api.bench.measure import Figure, SuiteResult, Target, alternating, paired_ratio
from marl_api.training.setup import compose_training, prepare
from marl_api.policies.networks import BLOCK, GPU_BLOCK, NetworkPolicy, TerminalCost, policy_features
from marl_api.rollout import MultiagentRollout, Work
from marl_api.training import checkpoint, state
from marl_api.training.distil import Targets, distil
from marl_api.training.load import trained
from marl_api.training.sample import sample_states

PEAK_SIZE = 2048  # the square matrix product that gives the machine's float32 rate


def distilled(settings, states: torch.Tensor, problem, cfg):
    """`(policy network, value network)`: fresh ones, the policy distilled from the heuristic at
    `states`."""
    fresh = state.fresh(problem, cfg)
    features = policy_features(problem, states, **fresh.policy.inputs)
    labels = problem.base_policy()(states)
    distil(
        fresh.policy,
        fresh.policy_optimizer,
        Targets(features, problem.control_mask(states), labels, labels),
        OmegaConf.merge(cfg.policy, {"epochs": settings.distil_epochs, "loss": "cross_entropy"}),
        torch.Generator().manual_seed(settings.seed),
        lambda iterable, **_: iterable,
    )
    return fresh.policy, fresh.value


def mlp_flops(network, rows: int) -> int:
    """Multiply-adds of the agents' MLPs on `rows` states, times two."""
    return 2 * rows * sum(weight.numel() for weight in network.nets.weights)


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    cfg = compose_training(settings.config, [])
    cfg.device = str(device)
    run_ = trained(checkpoint.resolve(settings.checkpoint)[2], device) if settings.checkpoint is not None else None
    problem = prepare(cfg) if run_ is None else run_.problem
    generator = torch.Generator().manual_seed(settings.seed)
    heuristic = problem.base_policy()
    x = sample_states(problem, heuristic, settings.states, max(settings.states // 4, 1), 60, 0.1, generator)
    if run_ is None:
        policy_net, value_net = distilled(settings, x, problem, cfg)
    else:
        policy_net, value_net = run_.policy_net, run_.value_net
    policy = NetworkPolicy(problem, policy_net)
    u = heuristic(x)
    w = problem.sample_disturbance((len(x),), generator)
    features = policy_features(problem, x, **policy_net.inputs)

    def mlps():
        with torch.inference_mode():
            return [policy_net(block) for block in features.split(BLOCK if device.type == "cpu" else GPU_BLOCK)]

    a, b = torch.randn(2, PEAK_SIZE, PEAK_SIZE, generator=generator).to(device)
    calls = {
        "heuristic mu^0(x)": lambda: heuristic(x),
        "problem.step(x, mu^0(x), w)": lambda: problem.step(x, u, w),
        "policy_features(x)": lambda: policy_features(problem, x, **policy_net.inputs),
        "the agents' MLPs": mlps,
        "NetworkPolicy(x)": lambda: policy(x),
        "matrix product": lambda: a @ b,
    }
    call_seconds, _, _ = alternating(calls, settings.repeats)
    gflop = mlp_flops(policy_net, len(x)) / 1e9
    figures = []
    for name, values in call_seconds.items():
        if name == "matrix product":
            continue
        work = {"states": len(x), "gflop": gflop} if name == "the agents' MLPs" else {"states": len(x)}
        figures.append(Figure(f"{name}, {len(x)} states: ms", "ms", [1000 * s for s in values], work=work))
    peak = Figure(
        f"float32 matrix product, {PEAK_SIZE}^3: GFLOP/s",
        "GFLOP/s",
        [2 * PEAK_SIZE**3 / 1e9 / s for s in call_seconds["matrix product"]],
    )
    gflops = Figure("the agents' MLPs: GFLOP/s", "GFLOP/s", [gflop / s for s in call_seconds["the agents' MLPs"]])
    policy_ratio = paired_ratio(
        "NetworkPolicy / problem.step, round by round",
        call_seconds["NetworkPolicy(x)"],
        call_seconds["problem.step(x, mu^0(x), w)"],
    )
    least_policy_ratio = paired_ratio(
        "NetworkPolicy / step, at least: MLPs at the matrix rate",
        [gflop / rate for rate in peak.values],
        call_seconds["problem.step(x, mu^0(x), w)"],
    )
    figures += [
        peak,
        gflops,
        paired_ratio("the agents' MLPs / the matrix product, GFLOP/s", gflops.values, peak.values),
    ]
    figures += [policy_ratio, least_policy_ratio]

    terminal_cost = TerminalCost(problem, value_net)
    decision_states = x[: settings.rollout_states]
    decisions = {}
    for name, base in (("heuristic", heuristic), ("network", policy)):
        controller = MultiagentRollout(
            problem, base, samples=settings.samples, truncation=settings.truncation, terminal_cost=terminal_cost
        )

        def decide(controller=controller):
            controller.work = Work()
            controller(decision_states, torch.Generator().manual_seed(settings.seed))
            return controller.work

        decisions[name] = decide
    seconds, _, works = alternating(decisions, settings.repeats)
    checks = {}
    for name, work in works.items():
        figures.append(
            Figure(
                f"multiagent rollout on the {name} base, {len(decision_states)} states: ms",
                "ms",
                [1000 * s for s in seconds[name]],
                work={"q_factors": work.q_factors, "agent_steps": work.agent_steps},
            )
        )
        checks[f"rollout on the {name} base: Q-factors = states (m (q - 1) + 1)"] = work.q_factors == len(
            decision_states
        ) * expected_q_factors("multiagent", problem.num_agents, problem.num_controls)
    rollout_ratio = paired_ratio(
        "rollout batch, network / heuristic base, round by round", seconds["network"], seconds["heuristic"]
    )
    # the base policy runs at every stage after a trajectory's first: agent-steps / m less the first stages
    base_calls = works["network"].agent_steps // problem.num_agents - works["network"].q_factors * settings.samples
    least_extra = base_calls * (
        gflop / len(x) / peak.median - statistics.median(call_seconds["heuristic mu^0(x)"]) / len(x)
    )
    least_rollout_ratio = Figure(
        "rollout, network / heuristic base, at least: MLPs at matrix rate",
        "x",
        [1 + least_extra / statistics.median(seconds["heuristic"])],
        work={"base_calls": base_calls, "agents": problem.num_agents},
    )
    figures += [rollout_ratio, least_rollout_ratio]
    notes = [
        f"{problem!r}; policy network {'of ' + settings.checkpoint if settings.checkpoint else 'distilled from the heuristic'}"
        f" ({sum(p.numel() for p in policy_net.parameters())} weights, view {policy_net.view!r}); "
        f"the agents' MLPs: {gflops.median:.1f} GFLOP/s; rollout: {settings.samples} samples, truncation "
        f"{settings.truncation}, terminal cost J~"
    ]
    targets = (
        []
        if quick
        else [
            Target(
                "network: NetworkPolicy / problem.step",
                policy_ratio.median,
                settings.target_policy_ratio,
                at_most=True,
                unit="x",
            ),
            Target(
                "network: rollout batch, network base / heuristic base",
                rollout_ratio.median,
                settings.target_rollout_ratio,
                at_most=True,
                unit="x",
            ),
            Target("network: the agents' MLPs", gflops.median, settings.target_gflops, at_most=False, unit="GFLOP/s"),
        ]
    )
    return SuiteResult("network", asdict(settings), figures, targets, checks, notes)
