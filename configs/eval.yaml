# marl-eval: paired evaluation of controllers on common episodes (marl_api/cli/eval.py).
# Each group holds one concern; every file is checked against its schema (marl_api/config/schema.py).
defaults:
  - /schema/marl_eval@_here_
  - problem: spiders_flies_grid
  - rollout: default
  - eval: default
  - _self_

# Controllers to evaluate, in table order, by their names in the catalogue (marl_api/catalogue.py):
# heuristic (mu^0), base (mu^k of a run; a problem alone: its heuristic), policy (mu^{k+1}, a trained
# run's), <p>_standard, <p>_multiagent, <p>_multiagent_ordered (rollouts of the policy <p>),
# autonomous (signaling with policy), autonomous_base (with the base), random, optimal. With a
# checkpoint or an export and no controllers given here: the run's own set (marl_api/cli/eval.py
# CHECKPOINT_DEFAULT, EXPORT_DEFAULT).
controllers: [base, base_multiagent, base_standard]
# A trained run (folder or checkpoint file) whose controllers to evaluate, with the run's own rollout
# settings but for the rollout.* keys given on the command line; null: none.
checkpoint: null
# A marl-export folder whose deployed policies to evaluate (by default heuristic, base, policy,
# autonomous, autonomous_base), with the rollout settings it deploys with (its metadata.json) but
# for the rollout.* keys given on the command line; null: none.
export: null
# Where the episodes run: model (the batched problem) or pettingzoo (PettingZoo's pursuit_v5
# itself, for problem=pursuit; needs pip install 'marl_api[pettingzoo]').
env: model
# torch threads (0: torch's default, one a core); one intra-op thread is the fastest on 2 cores.
threads: 1
# where the episodes and rollouts run: auto (the GPU when torch sees one, else the CPU), cpu, cuda, cuda:N
device: auto

hydra:
  run:
    dir: ${marl_fresh_folder:outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}}  # Hydra's default, this command's alone (<time>_1 for a second one that second)
  callbacks:
    run_lock:  # the run folder's lock, taken before Hydra writes .hydra/ there (marl_api.training.run_lock)
      _target_: marl_api.training.run_lock.LockOnRunStart
  job_logging:
    handlers:
      file:
        delay: true  # the log is made by the first line logged
  job:
    name: marl-eval
  help:
    app_name: marl-eval
    header: |
      marl-eval: paired evaluation of controllers on the same episodes and disturbance streams.
      Prints a table and writes eval.json in the run folder (hydra.run.dir).

        marl-eval problem=spiders_flies_grid controllers=[base,base_multiagent,base_standard] eval.episodes=1000 eval.seed=0

      Controllers: heuristic (mu^0), base (mu^k; a problem alone: its heuristic), policy (mu^{k+1}),
      <p>_standard, <p>_multiagent, <p>_multiagent_ordered (rollouts of the policy <p>), autonomous,
      autonomous_base, random, optimal (exact DP, small problems only); policy, its rollouts and
      autonomous need checkpoint=<trained run> or export=<marl-export folder>. In PettingZoo itself
      (problem=pursuit):

        marl-eval problem=pursuit env=pettingzoo controllers=[random,base,base_multiagent,autonomous_base] eval.max_steps=500
      Groups schema/* hold the schemas the other files are checked against.
    footer: |
      Powered by Hydra (https://hydra.cc); use --hydra-help for Hydra's own options.
