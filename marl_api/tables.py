"""Lookups in small tables indexed by states (cells, sites), the inner loop of grid problems.

`lookup(table, i, j)` is `table[i, j]` for non-negative integer tensors, computed as one
`index_select` on the flattened table: on CPU several times faster than advanced indexing, which
this sort of lookup spends most of a simulated step in.
"""

from __future__ import annotations

import torch


def lookup(table: torch.Tensor, *indices: torch.Tensor) -> torch.Tensor:
    """`table[indices]` for broadcastable non-negative index tensors (one for each leading
    dimension of `table` they address); trailing dimensions of `table` are kept."""
    flat = indices[0]
    for index, size in zip(indices[1:], table.shape[1 : len(indices)]):
        flat = flat * size + index
    rest = table.shape[len(indices) :]
    rows = table.reshape(-1, *rest)
    return rows.index_select(0, flat.reshape(-1)).reshape(*flat.shape, *rest)
