# In-process (marl_api.backends.local): every phase in this process, the trainer's own batching.
defaults:
  - /schema/backend/backend@_here_
  - _self_

name: local
chunk_size: null   # null: one chunk a phase (trainer.chunk states in the improvement step)
address: null      # Ray's settings (backend=ray) do not apply
num_workers: null
max_retries: null
start_seconds: null
