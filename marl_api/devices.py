"""Where the tensors live: the one `device` setting of the trainer, the evaluator, the benchmarks
and the Python API.

`device="auto"` is the first GPU when torch sees one, else the CPU; `"cpu"`, `"cuda"` (the current
GPU) and `"cuda:N"` name one. Everything random stays device-free: the disturbances come from the
counter-based streams (`marl_api.streams`), integer hashes that give the same numbers on every
device, and whatever a `torch.Generator` draws (initial states, exploration, the networks' fitting
order) is drawn on the CPU and then moved, so a GPU run meets the CPU run's states and
disturbances. Checkpoints and exports hold CPU tensors (`on_cpu`): a run trained on one device
resumes, evaluates and deploys on another.
"""

from __future__ import annotations

import torch

CHOICES = "auto, cpu, cuda or cuda:N"


def resolve(spec, cpu_only: str | None = None) -> torch.device:
    """The `torch.device` that `spec` (a string of `CHOICES`, a `torch.device` or None for
    "auto") names; a GPU that this machine does not have is an error naming it, before any work.
    `cpu_only`: what the work is when it runs on the CPU whatever the device (an export's programs,
    PettingZoo, the Ray workers): then `auto` is the CPU and a GPU is an error saying why."""
    if spec is None or spec == "auto":
        spec = "cpu" if cpu_only is not None or not torch.cuda.is_available() else "cuda"
    try:
        device = torch.device(spec)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be one of {CHOICES}, got {spec!r}") from None
    if device.type == "cpu":
        return torch.device("cpu")
    if device.type != "cuda":
        raise ValueError(f"device must be one of {CHOICES}, got {spec!r}")
    if cpu_only is not None:
        raise ValueError(f"device={spec}: {cpu_only} run on the CPU; use device=cpu (or auto)")
    if not torch.cuda.is_available():
        raise ValueError(f"device={spec!r}, but torch sees no GPU on this machine: use device=cpu or device=auto")
    index = torch.cuda.current_device() if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise ValueError(
            f"device={spec!r}, but this machine has {torch.cuda.device_count()} GPU(s): cuda:0 to "
            f"cuda:{torch.cuda.device_count() - 1}"
        )
    return torch.device("cuda", index)


def moved(value, device: torch.device):
    """`value` with every tensor in it (itself, or in a dict, list or tuple) on `device`."""
    if isinstance(value, torch.Tensor):
        return value.to(device)
    if isinstance(value, dict):
        return {key: moved(item, device) for key, item in value.items()}
    if isinstance(value, (list, tuple)) and any(isinstance(item, torch.Tensor) for item in value):
        return type(value)(moved(item, device) for item in value)
    return value


def on_cpu(value):
    """`moved(value, cpu)`: what a checkpoint or an export writes, so that it loads anywhere."""
    return moved(value, torch.device("cpu"))


def memory_check(device: torch.device, what: str, needed_bytes: int, setting: str, fraction: float = 0.5) -> None:
    """On a GPU, refuse (naming `setting`) a phase whose working set `needed_bytes` exceeds
    `fraction` of the device's memory now free, before it starts, instead of a CUDA out-of-memory
    error part way through; nothing to check on the CPU."""
    if device.type != "cuda":
        return
    free, total = torch.cuda.mem_get_info(device)
    if needed_bytes > fraction * free:
        raise ValueError(
            f"{what} needs about {needed_bytes / 2**30:.2f} GiB on {device}, more than {fraction:.0%} of its "
            f"{free / 2**30:.2f} GiB free (of {total / 2**30:.2f} GiB): lower {setting}"
        )


def of(problem) -> torch.device:
    """The device of `problem` (`Problem.device`; the CPU for an object without one)."""
    return getattr(problem, "device", torch.device("cpu"))
