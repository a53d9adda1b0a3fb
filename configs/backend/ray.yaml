# Ray (marl_api.backends.ray): improvement, value targets and evaluation episodes as Ray tasks.
# Results equal backend=local's for the same seed, whatever num_workers or chunk_size.
defaults:
  - /schema/backend/backend@_here_
  - _self_

name: ray
address: local     # local: start a Ray instance here; else a cluster (ray start --head prints it) or auto
num_workers: 2     # tasks at once (with address=local also the instance's CPUs)
chunk_size: 1024   # states or episodes a task
max_retries: 3     # tries again of a chunk whose worker died
