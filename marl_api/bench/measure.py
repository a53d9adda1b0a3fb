"""What every benchmark suite measures with: repeated timings summarised by their median and
spread, the peak resident memory of a block of work, and the machine the figures come from.

Peak memory is Linux's high-water mark of the resident set (`VmHWM` in `/proc/self/status`),
reset before the block by writing 5 to `/proc/self/clear_refs`, after `malloc_trim` has handed
freed heap pages back, so that it measures the block and not what ran before it. Where the reset
is not available the figure is the process's lifetime peak (`ru_maxrss`), and says so.
"""

from __future__ import annotations

import ctypes
import os
import platform
import resource
import statistics
import time
from dataclasses import dataclass, field

import torch


@dataclass
class Figure:
    """One measured quantity over repeats: `values` in `unit`; `work` holds exact counts
    (Q-factors, agent-steps) of one repeat."""

    name: str
    unit: str
    values: list[float]
    work: dict = field(default_factory=dict)

    @property
    def median(self) -> float:
        return statistics.median(self.values)

    @property
    def spread(self) -> tuple[float, float]:
        return min(self.values), max(self.values)

    def to_json(self) -> dict:
        low, high = self.spread
        return {
            "name": self.name,
            "unit": self.unit,
            "median": self.median,
            "min": low,
            "max": high,
            "repeats": len(self.values),
            "values": self.values,
            "work": self.work,
        }


@dataclass
class Target:
    """A speed target: `measured` must be at most (`at_most`) or at least `limit`."""

    description: str
    measured: float
    limit: float
    at_most: bool
    unit: str

    @property
    def met(self) -> bool:
        return self.measured <= self.limit if self.at_most else self.measured >= self.limit

    def to_json(self) -> dict:
        return {
            "description": self.description,
            "measured": self.measured,
            "limit": self.limit,
            "at_most": self.at_most,
            "unit": self.unit,
            "met": self.met,
        }


@dataclass
class SuiteResult:
    """What a suite returns: its figures, its targets (none in quick mode), exactness checks of
    its work counts (each must hold), notes, and `skipped`, the reason when it could not run here
    (an optional dependency missing: no figures then); the runner adds memory and load."""

    name: str
    settings: dict
    figures: list[Figure]
    targets: list[Target] = field(default_factory=list)
    checks: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    skipped: str = ""
    peak_rss_mib: float = 0.0
    peak_increase_mib: float = 0.0
    memory_method: str = ""
    load: dict = field(default_factory=dict)
    seconds: float = 0.0
    cpu_seconds: float = 0.0

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "settings": self.settings,
            "figures": [f.to_json() for f in self.figures],
            "targets": [t.to_json() for t in self.targets],
            "checks": self.checks,
            "notes": self.notes,
            "skipped": self.skipped,
            "peak_rss_mib": self.peak_rss_mib,
            "peak_increase_mib": self.peak_increase_mib,
            "memory_method": self.memory_method,
            "load_average": self.load,
            "seconds": self.seconds,
            "cpu_seconds": self.cpu_seconds,
        }


def synchronize() -> None:
    """Wait for the GPU's queued work, so that a clock stopped next measures it (nothing on the CPU)."""
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def timed(fn, repeats: int, warmup: bool = True) -> tuple[list[float], list[float], object]:
    """`(wall seconds, process CPU seconds, of each of `repeats` calls of fn(); the last result)`,
    after one untimed call (unless `warmup` is False) that warms caches and lookup tables. On a
    loaded machine the CPU seconds stay close to what the work costs, the wall seconds do not."""
    result = fn() if warmup else None
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = fn()
        synchronize()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return wall, cpu, result


def alternating(calls: dict, repeats: int) -> tuple[dict, dict, dict]:
    """`(wall seconds, process CPU seconds, last result)`, each a dict by the name of `calls`: one
    untimed call of each, then `repeats` rounds that call each in turn. The host's speed drifts
    by tens of percent within minutes; the calls of one round see the same drift, so the ratio of
    two calls' times taken round by round (`paired_ratio`) measures the code, not the minute."""
    results = {name: call() for name, call in calls.items()}
    wall, cpu = {name: [] for name in calls}, {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            results[name] = call()
            synchronize()
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return wall, cpu, results


def paired_ratio(name: str, numerator: list[float], denominator: list[float]) -> Figure:
    """The figure `numerator[i] / denominator[i]` of the rounds i of `alternating`."""
    if len(numerator) != len(denominator):
        raise ValueError(f"paired_ratio needs one value of each a round, got {len(numerator)} and {len(denominator)}")
    return Figure(name, "x", [a / b for a, b in zip(numerator, denominator)])


def _status_kib(key: str) -> int | None:
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak() -> bool:
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except OSError:
        pass
    try:
        with open("/proc/self/clear_refs", "w") as clear:
            clear.write("5")
        return True
    except OSError:
        return False


class DevicePeakMemory:
    """`PeakMemory` on a GPU: torch's allocator high-water mark during the block, `peak.mib`, and
    its rise above the memory allocated at the start, `peak.increase_mib`."""

    method = "torch.cuda.max_memory_allocated"

    def __init__(self, device: torch.device):
        self.device = device

    def __enter__(self) -> "DevicePeakMemory":
        synchronize()
        torch.cuda.reset_peak_memory_stats(self.device)
        self.start = torch.cuda.memory_allocated(self.device)
        return self

    def __exit__(self, *exc) -> None:
        synchronize()
        peak = torch.cuda.max_memory_allocated(self.device)
        self.mib, self.increase_mib = peak / 2**20, (peak - self.start) / 2**20


class PeakMemory:
    """`with PeakMemory() as peak: ...`; then `peak.mib` (the high-water mark of the resident set
    during the block), `peak.increase_mib` (above the resident set at its start) and
    `peak.method`."""

    def __enter__(self) -> "PeakMemory":
        self.resettable = _reset_peak()
        self.start_kib = _status_kib("VmRSS") or 0
        return self

    def __exit__(self, *exc) -> None:
        peak = _status_kib("VmHWM") if self.resettable else None
        if peak is None:
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
            self.method = "ru_maxrss (lifetime peak of the process)"
        else:
            self.method = "VmHWM reset at the start of the block"
        self.mib = peak / 1024
        self.increase_mib = max(peak - self.start_kib, 0) / 1024


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages: above `cores()` the figures were taken under load."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def device_name(device: torch.device) -> str:
    """`cpu`, or the GPU's name (`cuda:0 NVIDIA H100 80GB HBM3`)."""
    return str(device) if device.type == "cpu" else f"{device} {torch.cuda.get_device_name(device)}"


def machine(device: torch.device = torch.device("cpu")) -> dict:
    return {
        "device": device_name(device),
        "cpu": cpu_model(),
        "cores": cores(),
        "logical_cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset (active)"),
    }
