"""Phase 2 of an iteration (Fig. 7, Section IV-D): evaluate mu^k and fit J~_k.

The targets are Monte Carlo costs-to-go `J_mu(x) = Q_mu(x, mu(x))`, computed by the Q-factor engine
with the single candidate mu^k(x) at every sampled state (all states and samples in one batch),
over `truncation + 1` stages, through a backend (`marl_api.backends`) in chunks of
`backend.chunk_size` states that share the phase's seed (a target depends only on its state and the
seed, not on the chunking). The value network is fitted to them by least squares.
"""

from __future__ import annotations

import torch

from marl_api.backends import LocalBackend, chunk_bounds
from marl_api.rollout.qfactors import Work, q_factors


def cost_to_go(
    problem,
    policy,
    x: torch.Tensor,
    settings,
    generator: torch.Generator,
    max_batch: int,
    work: Work,
    backend=None,
    chunk: int | None = None,
    progress=None,
) -> torch.Tensor:
    """`float32[B]`: Monte Carlo estimates of J_mu at `x` with the `value` group's `samples` and
    `truncation` (`settings`), in chunks of `backend.chunk_size` (default `chunk`, one progress
    step each; the estimates do not depend on the chunking)."""
    backend = backend or LocalBackend()
    seed = int(torch.randint(1 << 31, (1,), generator=generator, device="cpu"))
    shared = {
        "problem": problem,
        "policy": policy,
        "samples": settings.samples,
        "truncation": settings.truncation,
        "seed": seed,
        "max_batch": max_batch,
    }
    chunks = [x[a:b] for a, b in chunk_bounds(len(x), backend.chunk_size or chunk)]
    results = backend.map(cost_to_go_chunk, shared, chunks, progress, desc="value")
    for _, chunk_work in results:
        work.add(chunk_work)
    return torch.cat([estimate for estimate, _ in results])


def cost_to_go_chunk(shared: dict, x: torch.Tensor) -> tuple[torch.Tensor, Work]:
    """A backend task: `(J_mu estimates float32[b], work)` at the states `x[b]`."""
    work = Work()
    candidates = shared["policy"](x).unsqueeze(1)
    estimate = q_factors(
        shared["problem"],
        x,
        candidates,
        shared["policy"],
        samples=shared["samples"],
        truncation=shared["truncation"],
        seed=shared["seed"],
        max_batch=shared["max_batch"],
        work=work,
    )
    return estimate.mean[:, 0].to(torch.float32), work


def held_out_error(network, features: torch.Tensor, targets: torch.Tensor) -> dict:
    """`{"mse", "explained_variance"}` of `network` on states it was not fitted on: the mean squared
    error to their Monte Carlo targets and `1 - Var(target - J~) / Var(target)`."""
    with torch.no_grad():
        error = targets - network(features)
    variance = float(targets.var()) if len(targets) > 1 else float("nan")
    explained = 1.0 - float(error.var()) / variance if len(targets) > 1 and variance > 0 else float("nan")
    return {"mse": float(error.square().mean()), "explained_variance": explained}


def fit_value(
    network, optimizer, features: torch.Tensor, targets: torch.Tensor, settings, generator: torch.Generator, progress
) -> float:
    """Minimise the mean squared error of `network(features)` to `targets` with the `value` group's
    `epochs` and `batch_size` (`settings`); the last epoch's mean loss."""
    loss_sum = torch.zeros((), device=features.device)
    for _ in progress(range(settings.epochs), desc="value fit"):
        loss_sum = torch.zeros((), device=features.device)
        order = torch.randperm(len(features), generator=generator, device="cpu").to(features.device)
        for rows in order.split(settings.batch_size):
            loss = torch.nn.functional.mse_loss(network(features[rows]), targets[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            loss_sum += loss.detach() * len(rows)
    return float(loss_sum) / len(features)
