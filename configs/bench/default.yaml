# The suites' sizes: ${pick:FULL,QUICK} is FULL, or QUICK with quick=true.
defaults:
  - /schema/bench/bench@_here_
  - _self_

simulate:               # base-policy simulation, 10x10 grid, 10 spiders, 3 random flies
  size: [10, 10]
  spiders: 10
  flies: 3
  states: ${pick:4096,128}       # x samples = 65,536 trajectories in one batch: the engine's max_batch,
  samples: 16                   # the chunk the trainer's value phase simulates
  reference_states: ${pick:64,128}  # the plain-Python reference runs these states (quick: all)
  repeats: ${pick:15,2}          # rounds, each the engine's batch and then the reference
  target_ratio: 100.0           # engine / plain-Python reference agent-steps/s, round by round, the median at least
  max_batch: 65536              # trajectories simulated at once
  seed: 0

decision:               # one state, 20x20 grid, q = 5, 6 random flies
  size: [20, 20]
  flies: 6
  agents: ${pick:[2,4,8,16,32],[2,4]}
  samples: ${pick:16,4}
  truncation: ${pick:20,5}
  standard_limit_s: 10.0        # standard rollout is run only while predicted under this
  repeats: ${pick:7,2}
  target_ratio: 8.0             # multiagent t(32) / t(4), at most
  seed: 0

evaluate:               # paired evaluation, 10x10 grid, 2 spiders, 5 stationary flies, moves cost
  size: [10, 10]
  spiders: 2
  flies: 5
  episodes: ${pick:10000,300}
  max_steps: 200
  samples: 16                   # one sample is exact: the problem is deterministic
  truncation: null
  repeats: ${pick:3,1}
  target_seconds: 5.0           # multiagent rollout, all episodes, at most
  max_batch: 65536
  seed: 0

train:                  # one iteration of the trainer's config
  config: train
  overrides: ${pick:[],['problem=spiders_flies_small','trainer=smoke']}   # quick: the smoke preset on a 4x4 grid
  repeats: 1
  target_seconds: 60.0

network:                # a policy network as base policy, the trainer's default problem and networks
  config: train
  checkpoint: null              # a run or checkpoint file: its trained networks; null: distilled from the heuristic
  states: ${pick:65536,4096}
  distil_epochs: ${pick:10,2}
  rollout_states: ${pick:256,16}
  samples: 8                    # the trainer's rollouts: 8 samples, truncation 10, terminal cost J~
  truncation: 10
  repeats: ${pick:7,2}
  target_policy_ratio: 3.0      # NetworkPolicy / problem.step, at most
  target_rollout_ratio: 2.5     # rollout batch on the network / on the heuristic, at most
  target_gflops: 60.0           # the agents' MLPs, at least
  seed: 0

memory:                 # peak memory of q_factors as max_batch grows, and as the work grows
  size: [10, 10]
  spiders: 10
  flies: 3
  states: ${pick:64,16}
  max_batch: ${pick:[1024,4096,16384,65536],[512,2048]}
  fixed_max_batch: ${pick:4096,512}
  work: ${pick:[[5,16],[25,16],[25,64],[125,64]],[[5,4],[25,16]]}   # [candidates, samples]
  repeats: ${pick:3,1}
  target_work_ratio: 1.5        # peak at the largest work less its 8 B/trajectory costs / at the smallest, at most
  target_batch_ratio: 4.0       # peak at the largest max_batch / at the smallest, at least
  seed: 0

pursuit:                # batched Pursuit model vs PettingZoo's own step (skipped without pettingzoo[sisl])
  x_size: 16                    # PettingZoo's defaults: 16x16 grid, 30 evaders, 8 pursuers
  y_size: 16
  n_evaders: 30
  n_pursuers: 8
  batch: ${pick:4096,256}       # model states stepped at once
  model_steps: ${pick:100,10}   # model stages a repeat
  env_steps: ${pick:300,30}     # PettingZoo parallel steps a repeat
  repeats: ${pick:7,2}
  target_ratio: 1000.0          # model / PettingZoo agent-steps per wall second, at least
  seed: 0
