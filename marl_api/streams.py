"""Counter-based random streams: uniforms that are a pure function of (key, sample, time, index).

The Q-factor engine and the evaluator draw every disturbance from these streams instead of a
stateful generator, so that a trajectory's disturbances depend only on what identifies it (the
seed, the state it starts from or the episode, the Monte Carlo sample, the stage) and not on how
the work is batched, chunked or ordered. Common random numbers across candidate controls follow:
candidates of one state share the key. The mixing function is a 32-bit integer hash (Wellons'
"lowbias32"), computed in int64 tensors, in place on fresh tensors; a value folded in that is a
Python int (a stage, a seed) is hashed in Python, with the same result.
"""

from __future__ import annotations

import functools

import torch

_MASK = 0xFFFFFFFF
_GOLDEN = 0x9E3779B9
_PYTHON_STATES = 16  # state_keys hashes at most this many states in Python ints


def mix_int(h: int) -> int:
    """`mix` of one Python int."""
    h &= _MASK
    h ^= h >> 16
    h = (h * 0x7FEB352D) & _MASK
    h ^= h >> 15
    h = (h * 0x846CA68B) & _MASK
    return h ^ (h >> 16)


def combine_int(h: int, value: int) -> int:
    """`combine` of Python ints."""
    return mix_int(h ^ mix_int(value + _GOLDEN))


def _mix_(h: torch.Tensor) -> torch.Tensor:
    """`mix` in place, of an int64 tensor that already holds 32-bit values."""
    h ^= h >> 16
    h.mul_(0x7FEB352D).bitwise_and_(_MASK)
    h ^= h >> 15
    h.mul_(0x846CA68B).bitwise_and_(_MASK)
    h ^= h >> 16
    return h


def mix(h: torch.Tensor) -> torch.Tensor:
    """A bijective avalanche hash of 32-bit values held in int64."""
    return _mix_(h & _MASK)


def combine(h: torch.Tensor, value) -> torch.Tensor:
    """Fold `value` (int or int tensor) into the running hash `h`."""
    if isinstance(value, int):
        return _mix_((h ^ mix_int(value + _GOLDEN)).bitwise_and_(_MASK))
    return mix(h ^ mix(torch.as_tensor(value, dtype=torch.int64, device=h.device) + _GOLDEN))


@functools.lru_cache(maxsize=64)
def _index_hashes(n: int, device: torch.device) -> torch.Tensor:
    """`mix(i + golden)` for i < n, on `device`: the hashes `uniforms` folds in, one an index
    (read only)."""
    return torch.tensor([mix_int(i + _GOLDEN) for i in range(n)], dtype=torch.int64, device=device)


def state_keys(x: torch.Tensor, state_ndim: int, seed: int) -> torch.Tensor:
    """`int64[*batch]` keys: a hash of each state's content and the seed, folded in value by
    value; for a few states (a rollout decision's) in Python ints, which is faster there."""
    flat = x.reshape(*x.shape[: x.dim() - state_ndim], -1)
    if flat[..., 0].numel() <= _PYTHON_STATES:
        keys = []
        for state in flat.reshape(-1, flat.shape[-1]).tolist():
            h = mix_int(seed)
            for value in state:
                h = combine_int(h, int(value))
            keys.append(h)
        return torch.tensor(keys, dtype=torch.int64, device=x.device).reshape(flat.shape[:-1])
    values = mix(flat.to(torch.int64) + _GOLDEN)  # the hashes of the values, all at once
    h = torch.full(flat.shape[:-1], mix_int(seed), dtype=torch.int64, device=x.device)
    for i in range(flat.shape[-1]):
        h = _mix_(h ^ values[..., i])
    return h


def uniforms(keys: torch.Tensor, time: int, shape: tuple[int, ...]) -> torch.Tensor:
    """`float32[*keys.shape, *shape]` uniforms in [0, 1) for stage `time` of each stream."""
    h = combine(keys, time)
    n = 1
    for s in shape:
        n *= s
    bits = _mix_(h.unsqueeze(-1) ^ _index_hashes(n, keys.device))
    bits >>= 8
    return bits.to(torch.float32).mul_(1.0 / (1 << 24)).reshape(*keys.shape, *shape)
