"""`marl-bench`'s suites, one file a suite: `simulate`, `decision`,
`evaluate`, `train`, `network`, `memory`, and `pursuit` (the batched `Pursuit` model against
PettingZoo's own `step`, skipped where PettingZoo is not installed); each has
`run(settings, quick, device) -> SuiteResult` (on the device of `marl-bench device=`; `pursuit` on the CPU). `measure` holds the timing and memory tools, `report`
writes BENCHMARKS.md and its JSON, `reference` is the plain-Python simulator that `simulate`
compares against."""

from marl_api.bench import decision, evaluate, memory, network, pursuit, simulate, train

SUITES = {
    "simulate": simulate.run,
    "decision": decision.run,
    "evaluate": evaluate.run,
    "train": train.run,
    "network": network.run,
    "memory": memory.run,
    "pursuit": pursuit.run,
}
