# @package _global_
# The default run: 4 iterations of approximate multiagent PI on the default problem, within
# 15 minutes on 2 cores (the measured runs are in docs/results.md).
trainer:
  iterations: 4
  states: 60000        # states sampled an iteration
  trajectories: 10000  # episodes of mu^k they are sampled from
  horizon: 60          # stages of each of those episodes at most
  exploration: 0.1     # chance that an agent's control is random while sampling
  holdout: 0.05       # states held out of the value fit and distillation (diagnostics)
  chunk: 4096         # states a rollout call (one progress step)
  improve_samples: [8, 8, 16]  # samples a Q-factor of the improvement step at iterations 0, 1, .. (the last repeats)
  improve_significance: [0.0]  # significance rule of the improvement step at iterations 0, 1, .. (rollout.significance: the evaluation's)
  alternative_significance: [2.0]  # rules also tried: their labels distilled too, each replacing the network chosen so far only when it plays clearly better alone on label_episodes fresh episodes ([]: none)
  terminal_cost: true  # J~_k as the terminal cost of truncated rollout
  revisit: 0.25        # states sampled again from mu^(k+1), as a fraction of states, labelled by rollout of mu^k and distilled with the rest
  defer_below: [0.5, 0.7, 0.9]  # mu^(k+1) plays the heuristic's control where its network's most probable control is below this; tried on policy_episodes fresh episodes against never deferring, one kept only when clearly better ([]: never)
  label_episodes: 1000  # the first evaluation episodes on which the improvement step's rollout must beat mu^k (0: no check)
  policy_episodes: 100000  # paired episodes comparing mu^k and mu^{k+1} alone (seeded like eval)
  keep_better: true    # mu^k stays the base when mu^{k+1} costs more there, or finishes fewer without a step clearly below 0 (false: always mu^{k+1}, Fig. 7)
  rollout_every: 1     # the rollout controllers are evaluated every this many iterations and at the last; mu^k and mu^{k+1} alone at every one
  seed: 0
  keep_last: 3         # checkpoints kept
  threads: 1           # torch threads (0: torch's default); results are bit for bit for one thread count on one CPU model
  gif: true            # animate one evaluation episode of the final controllers
