# marl-export: a trained run as torch.export programs and metadata.json (marl_api/cli/export.py).
defaults:
  - /schema/marl_export@_here_
  - override hydra/job_logging: stdout
  - _self_

checkpoint: ???   # a run folder (its newest good checkpoint) or a checkpoint file
out: ???          # the folder to write; refused when it is not empty, unless replace=true
replace: false    # true: replace a non-empty out folder whole (no file of an older export stays)
format: torch     # torch: .pt2 programs; onnx: also .onnx files (needs onnx and onnxscript)

hydra:
  run:
    dir: ${marl_new_folder:${out}}
  output_subdir: null
  job:
    chdir: false
