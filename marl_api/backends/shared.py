"""Content-addressed pickles of what a backend's chunks share: what travels to the Ray
workers, each object once.

`SharedPickles.key(value)` pickles `value` and returns its fingerprint, a hash of the pickle. Every
problem (`marl_api.problems.Problem`) and network (`torch.nn.Module`, whole) inside a value is
pickled on its own and stands in the value's pickle as a reference to its fingerprint: the problem,
which the phases' shared values all hold (inside the base policy, the terminal cost, the
controllers), and the weights of mu^k, which the value targets, the improvement and the evaluation
use, are each one pickle however many values hold them. A tensor's storage is pickled as its bytes
(not, as by default, with its address in memory), so equal weights give the same fingerprint, a copy
of a network included, and weights changed in place (the value network after its fit) a new one.

`load(data, part)` unpickles on a worker, `part(fingerprint)` giving the object of a reference.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import sys
from typing import Callable

import torch
from ray import cloudpickle

from marl_api.problems import Problem


def storage_from_bytes(data: bytes, dtype: torch.dtype) -> torch.storage.TypedStorage:
    """The storage of `dtype` elements whose bytes are `data` (a copy)."""
    untyped = torch.UntypedStorage.from_buffer(data, dtype=torch.uint8)
    return torch.storage.TypedStorage(wrap_storage=untyped, dtype=dtype, _internal=True)


def storage_bytes(storage: torch.storage.TypedStorage) -> bytes:
    """The bytes of a CPU storage."""
    return bytes(torch.empty(0, dtype=torch.uint8).set_(storage._untyped_storage).numpy())


class PartPickler(cloudpickle.Pickler):
    """Pickles `root`: its problems and networks as references to their own pickles (a network
    whole: the modules inside a network stay in its pickle), CPU storages as their bytes."""

    def __init__(self, file, root, pickles: "SharedPickles"):
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.root, self.pickles = root, pickles

    def persistent_id(self, obj):
        if obj is self.root:
            return None
        network = isinstance(obj, torch.nn.Module) and not isinstance(self.root, torch.nn.Module)
        return self.pickles.key(obj) if network or isinstance(obj, Problem) else None

    def reducer_override(self, obj):
        # `_untyped_storage`: TypedStorage's public accessors warn that TypedStorage is deprecated,
        # but torch still pickles tensors through it; were it to stop, storages would fall back to
        # torch's own pickling (still correct, only copies of a network would get new fingerprints).
        if type(obj) is torch.storage.TypedStorage and obj._untyped_storage.device.type == "cpu":
            return storage_from_bytes, (storage_bytes(obj), obj.dtype)
        return super().reducer_override(obj)


class SharedPickles:
    """The pickles of some shared values and of the problems and networks inside them, by
    fingerprint (`pickles`); an object met twice is pickled once."""

    def __init__(self):
        self.pickles: dict[str, bytes] = {}
        self.keys: dict[int, tuple[str, object]] = {}  # id(object) -> (fingerprint, object)

    def key(self, value) -> str:
        """The fingerprint of `value`'s pickle, entered with its parts' into `pickles`."""
        if id(value) in self.keys:
            return self.keys[id(value)][0]
        buffer = io.BytesIO()
        PartPickler(buffer, value, self).dump(value)
        data = buffer.getvalue()
        key = sys.intern(
            hashlib.blake2b(data, digest_size=16).hexdigest()
        )  # one str: a pickle that refers to two copies is one that refers to one twice
        self.pickles[key] = data
        self.keys[id(value)] = (key, value)
        return key


class PartUnpickler(pickle.Unpickler):
    """Unpickles a `SharedPickles` pickle, its references through `part`."""

    def __init__(self, file, part: Callable[[str], object]):
        super().__init__(file)
        self.part = part

    def persistent_load(self, key: str):
        return self.part(key)


def load(data: bytes, part: Callable[[str], object]):
    """The object of the pickle `data`; `part(fingerprint)` is the object of a reference in it."""
    return PartUnpickler(io.BytesIO(data), part).load()
