# Ray (marl_api.backends.ray): improvement, value targets and evaluation episodes on long-lived Ray workers.
# Results equal backend=local's for the same seed, whatever num_workers or chunk_size.
defaults:
  - /schema/backend/backend@_here_
  - _self_

name: ray
address: local     # local: start a Ray instance here; else a cluster, host:port or ray://host:port (ray start --head prints it), or auto
num_workers: 2     # workers, one chunk each at a time (with address=local also the instance's CPUs)
chunk_size: 1024   # states or episodes a chunk
max_retries: 3     # tries again of a chunk whose worker died
start_seconds: 120  # how long the workers may take to start (more for a cluster that adds nodes)
