"""`marl-bench` (also `python -m marl_api.cli.bench`): the benchmark suites of `marl_api.bench`.

    marl-bench                  # every suite at full size; writes BENCHMARKS.md and BENCHMARKS.json
    marl-bench suite=decision   # one suite
    marl-bench quick=true       # every suite small, under a minute (a smoke test; no target checked)

composes `configs/bench.yaml` (group `bench`: the suites' sizes), sets the torch threads (`threads`,
0: one a core), runs the suites, each with its peak resident memory and the load average around
it, prints the table and writes the report to `output` (relative to the directory the command
runs in), keeping the report's hand-written notes, each file whole or not at all. It holds its
Hydra run folder throughout (`marl_api.training.run_lock`: a second command into it is refused at
once). It exits non-zero when an exactness check of a work count fails, or with one line when
the file system refuses the report; a target that is not met is reported, not an error.

OpenMP's idle threads sleep instead of spinning (`OMP_WAIT_POLICY=PASSIVE`, unless the
environment sets it; it takes effect only when this module is imported before torch, as by the
console script): on a machine shared with other processes, spinning threads that wait for a
descheduled peer made 2-thread runs 10 to 50 times slower than 1-thread runs (BENCHMARKS.md).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import datetime  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
import torch  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from marl_api.bench import SUITES, report  # noqa: E402
from marl_api.bench.measure import PeakMemory, cores, load_average, machine  # noqa: E402
from marl_api.cli import bench_schema, refused, signals  # noqa: E402
from marl_api import devices  # noqa: E402
from marl_api.config.validate import ConfigError, check_device, check_keys  # noqa: E402
from marl_api.training.checkpoint import WriteError  # noqa: E402
from marl_api.training.run_lock import RunLocked, held  # noqa: E402

bench_schema.register()


def suite_names(cfg: DictConfig) -> list[str]:
    if cfg.suite == "all":
        return list(SUITES)
    if cfg.suite not in SUITES:
        raise ConfigError(f"suite must be 'all' or one of {list(SUITES)}, got {cfg.suite!r}")
    return [cfg.suite]


def set_threads(threads: int) -> int:
    """`torch.set_num_threads`: `threads`, or one a core with 0; the number set."""
    if isinstance(threads, bool) or threads < 0:
        raise ConfigError(f"threads must be an integer >= 0 (0: one a core), got {threads!r}")
    torch.set_num_threads(threads or cores())
    return torch.get_num_threads()


def run_suites(cfg: DictConfig, names: list[str], say=print) -> list:
    """Run the suites `names` with the settings of `cfg` on its device; their results, with memory,
    load and duration added."""
    device = devices.resolve(cfg.device)
    results = []
    for name in names:
        settings = OmegaConf.to_object(cfg.bench[name])
        say(f"marl-bench: suite {name} ...")
        start_load, start, start_cpu = load_average(), time.perf_counter(), time.process_time()
        with PeakMemory() as peak:
            result = SUITES[name](settings, cfg.quick, device)
        result.seconds, result.cpu_seconds = time.perf_counter() - start, time.process_time() - start_cpu
        result.peak_rss_mib, result.peak_increase_mib, result.memory_method = peak.mib, peak.increase_mib, peak.method
        result.load = {"start": start_load, "end": load_average()}
        results.append(result)
    return results


def command_line(overrides) -> str:
    return " ".join(["marl-bench", *overrides])


def check_output(output: str) -> Path:
    """The report's path, refused before any benchmark runs unless its folder exists and is
    writable."""
    path = Path(output)
    folder = path.parent if str(path.parent) else Path(".")
    if path.suffix != ".md":
        raise ConfigError(f"output must name a Markdown file (.md; the JSON goes beside it), got {output!r}")
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise ConfigError(f"output={output}: {folder} is not a folder this process can write in")
    return path


def run(cfg: DictConfig, command: str, say=print) -> list:
    """Check the keys and the output path, run, print the table and write the report; the results."""
    check_keys(cfg)
    check_device(cfg.device)
    path = check_output(cfg.output)
    names = suite_names(cfg)
    set_threads(cfg.threads)
    results = run_suites(cfg, names, say)
    say(report.table(results))
    date = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    json_path = report.write(path, results, machine(devices.resolve(cfg.device)), command, date, cfg.quick)
    say(f"marl-bench: wrote {path} and {json_path}")
    return results


@hydra.main(config_path="../configs", config_name="bench", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """The console script, holding the Hydra run folder's lock throughout: a `ConfigError` (which
    leaves nothing), a folder held by another command, a report the file system refuses or a
    failed exactness check exits non-zero."""
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        with (
            signals.stopped("marl-bench", "no report was written"),
            held(out_dir, "marl-bench", "give another hydra.run.dir=") as lock,
        ):
            try:
                results = run(
                    cfg, command_line(HydraConfig.get().overrides.task), say=lambda text: print(text, flush=True)
                )
            except ConfigError:
                lock.discard()
                refused.discard(out_dir)
                raise
    except (ConfigError, RunLocked, WriteError) as err:
        raise SystemExit(f"marl-bench: error: {err}") from None
    failed = [f"{r.name}: {check}" for r in results for check, ok in r.checks.items() if not ok]
    if failed:
        sys.exit("marl-bench: exactness checks failed: " + "; ".join(failed))


if __name__ == "__main__":
    main()
