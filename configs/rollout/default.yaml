# Rollout controller settings (marl_api.rollout).
defaults:
  - /schema/rollout/rollout@_here_
  - _self_

samples: 64          # Monte Carlo samples per Q-factor (one is exact on a deterministic problem)
truncation: null     # base-policy stages after the first; null: simulate until termination
max_batch: 65536     # trajectories simulated at once (bounds memory)
max_candidates: 4096 # the most joint controls standard rollout accepts (q^m)
order: null          # multiagent agent order: null (0..m-1), a permutation, or optimized
passes: 1            # rounds of multiagent rollout (Section IV-B)
significance: 0.0    # keep the base control unless another beats it by this many standard errors
fallback: base       # autonomous rollout keeps on a tie its base control (base) or its signaling control (signal), and assumes the agents after it keep theirs
