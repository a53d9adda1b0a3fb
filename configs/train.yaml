# marl-train: approximate multiagent policy iteration (marl_api/cli/train.py).
# Each group holds one concern; every file is checked against its schema (marl_api/config/schema.py,
# marl_api/config/train_schema.py). `trainer` comes last: a preset (trainer=smoke) may set any key.
defaults:
  - /schema/marl_train@_here_
  - problem: spiders_flies_grid
  - rollout: train
  - eval: train
  - policy: default
  - value: default
  - backend: local
  - _self_
  - trainer: default

name: null       # the run folder is checkpoints/<name>; null: checkpoints/<date>_<time>
resume: null     # a run folder or checkpoint to continue, with the run's own config
discard_newer: false  # true: resume from a checkpoint file that newer checkpoints follow, overwriting them
progress: true   # tqdm bars per phase (shown only on a terminal)
device: auto     # where the tensors live: auto (the GPU when torch sees one, else the CPU), cpu, cuda, cuda:N

hydra:
  run:  # oc.select: `--cfg hydra` prints this node without the job's keys
    dir: ${marl_run_dir:${oc.select:resume,null},${oc.select:name,null},${now:%Y-%m-%d_%H-%M-%S}}
  sweep:
    dir: checkpoints/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  output_subdir: null  # the run's own config.yaml records it; a later command never rewrites a run's files
  job_logging:
    handlers:
      file:
        delay: true  # train.log is made by the first line logged, so a refused command makes none
