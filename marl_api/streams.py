"""Counter-based random streams: uniforms that are a pure function of (key, sample, time, index).

The Q-factor engine and the evaluator draw every disturbance from these streams instead of a
stateful generator, so that a trajectory's disturbances depend only on what identifies it (the
seed, the state it starts from or the episode, the Monte Carlo sample, the stage) and not on how
the work is batched, chunked or ordered. Common random numbers across candidate controls follow:
candidates of one state share the key. The mixing function is a 32-bit integer hash (Wellons'
"lowbias32"), computed in int64 tensors.
"""
from __future__ import annotations

import torch

_MASK = 0xFFFFFFFF


def mix(h: torch.Tensor) -> torch.Tensor:
    """A bijective avalanche hash of 32-bit values held in int64."""
    h = h & _MASK
    h = h ^ (h >> 16)
    h = (h * 0x7FEB352D) & _MASK
    h = h ^ (h >> 15)
    h = (h * 0x846CA68B) & _MASK
    return h ^ (h >> 16)


def combine(h: torch.Tensor, value) -> torch.Tensor:
    """Fold `value` (int or int tensor) into the running hash `h`."""
    return mix(h ^ mix(torch.as_tensor(value, dtype=torch.int64) + 0x9E3779B9))


def state_keys(x: torch.Tensor, state_ndim: int, seed: int) -> torch.Tensor:
    """`int64[*batch]` keys: a hash of each state's content and the seed."""
    flat = x.reshape(*x.shape[: x.dim() - state_ndim], -1).to(torch.int64)
    h = mix(torch.full(flat.shape[:-1], seed & _MASK, dtype=torch.int64))
    for i in range(flat.shape[-1]):
        h = combine(h, flat[..., i])
    return h


def uniforms(keys: torch.Tensor, time: int, shape: tuple[int, ...]) -> torch.Tensor:
    """`float32[*keys.shape, *shape]` uniforms in [0, 1) for stage `time` of each stream."""
    h = combine(keys, time)
    n = 1
    for s in shape:
        n *= s
    index = torch.arange(n, dtype=torch.int64)
    bits = combine(h.unsqueeze(-1), index)
    return ((bits >> 8).to(torch.float32) * (1.0 / (1 << 24))).reshape(*keys.shape, *shape)
