# marl-bench: the speed and memory benchmarks (marl_api/cli/bench.py, suites in marl_api/bench/).
# The sizes of each suite are in bench/default.yaml, checked against marl_api/cli/bench_schema.py.
defaults:
  - /schema/marl_bench@_here_
  - bench: default
  - _self_

# all, or one suite: simulate, decision, evaluate, train, network, memory, pursuit (needs PettingZoo; skipped without it)
suite: all
# true: every suite small (the second value of each ${pick:FULL,QUICK}), a smoke test under a minute
quick: false
# torch threads (torch.set_num_threads); 0: one a core this process may use. One thread is the
# default: the simulation is many small element-wise ops, and on this 2-core machine the simulate
# suite ran at 47.3 M agent-steps/s with 1 thread and 30.6 M with 2 (marl-bench suite=simulate threads=N).
threads: 1
# where the suites run: auto (the GPU when torch sees one, else the CPU), cpu, cuda, cuda:N
device: auto
# the report; the same figures as JSON go beside it (BENCHMARKS.json)
output: BENCHMARKS.md

hydra:
  job:
    name: marl-bench
  run:
    dir: ${marl_fresh_folder:outputs/bench/${now:%Y-%m-%d}/${now:%H-%M-%S}}
  help:
    app_name: marl-bench
    header: |
      marl-bench: speed and memory of simulation, rollout decisions, evaluation, training, the
      Q-factor engine, and the batched Pursuit model against PettingZoo's own step. Prints a table and writes BENCHMARKS.md and BENCHMARKS.json (output=...).

        marl-bench                      # every suite at full size
        marl-bench suite=decision       # one suite
        marl-bench quick=true           # every suite small, under a minute
    footer: |
      Powered by Hydra (https://hydra.cc); use --hydra-help for Hydra's own options.
