"""Phase 2 of an iteration (Fig. 7, Section IV-D): evaluate mu^k and fit J~_k.

The targets are Monte Carlo costs-to-go `J_mu(x) = Q_mu(x, mu(x))`, computed by the Q-factor engine
with the single candidate mu^k(x) at every sampled state (all states and samples in one batch),
over `truncation + 1` stages. The value network is fitted to them by least squares.
"""
from __future__ import annotations

import torch

from marl_api.rollout.qfactors import Work, q_factors


def cost_to_go(problem, policy, x: torch.Tensor, samples: int, truncation: int, generator: torch.Generator,
               max_batch: int, work: Work) -> torch.Tensor:
    """`float32[B]`: Monte Carlo estimates of J_mu at `x`."""
    seed = int(torch.randint(1 << 31, (1,), generator=generator))
    candidates = policy(x).unsqueeze(1)
    estimate = q_factors(problem, x, candidates, policy, samples=samples, truncation=truncation, seed=seed,
                         max_batch=max_batch, work=work)
    return estimate.mean[:, 0].to(torch.float32)


def fit_value(network, optimizer, features: torch.Tensor, targets: torch.Tensor, epochs: int, batch_size: int,
              generator: torch.Generator, progress) -> float:
    """Minimise the mean squared error of `network(features)` to `targets`; the last epoch's mean loss."""
    loss_sum = torch.zeros(())
    for _ in progress(range(epochs), desc="value fit"):
        loss_sum = torch.zeros(())
        order = torch.randperm(len(features), generator=generator)
        for rows in order.split(batch_size):
            loss = torch.nn.functional.mse_loss(network(features[rows]), targets[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            loss_sum += loss.detach() * len(rows)
    return float(loss_sum) / len(features)
