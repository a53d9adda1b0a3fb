"""PettingZoo interop (needs `pip install 'marl_api[pettingzoo]'`).

- `bridge`: the state bridge between a live `pursuit_v5` environment and the batched `Pursuit`
  model (read, write, the disturbance that reproduces the environment's next step);
- `evaluate`: controllers acting in the real environment, paired over PettingZoo seeds;
- `adapter`: `ParallelEnvProblem`, a `Problem` over any `ParallelEnv` with user save and restore;
- `throughput`: agent-steps per second of the batched model against PettingZoo's own `step`.
"""
