# DFL on Gaia with each silo's recordings in its own folder (data.partition: local): silo r reads only
# data/fleet/<its name>/training (and its own data/fleet/<its name>/testing), never another silo's files.
#   data/fleet/Virginia/training/<drive>/{images/, sync_steering.txt}
#   data/fleet/Virginia/testing/<drive>/...        (optional: the silo's own test set)
#   ...one folder per silo of the topology (python -m dfl.topology show gaia lists the names)
# Run:  dfl run launch/local.yaml      Audit what crossed each silo's boundary:  DFL_AUDIT=runs/audit dfl run ...
topology:
  name: gaia
  overlay: ring
links:
  mode: emulate
  compute_ms: null
model:
  name: fadnet
  norm: group             # GroupNorm: no statistics to disagree between silos (and what DP-SGD needs)
data:
  format: dronet
  partition: local
  root: data/fleet/{name}  # or data.silos: [folder of silo 0, folder of silo 1, ...]
  input_size: 64
  channels: 1
train:
  rounds: 600
  batch_size: 32
  lr: 0.002
  decay: cosine
  warmup: 0.05
  augment:
    flip: true
    brightness: 0.2
    contrast: 0.2
  dp:
    enabled: false        # true: DP-SGD on every silo (pip install 'dfl[privacy]'); epsilon in metrics.jsonl
    noise_multiplier: 1.0
    max_grad_norm: 1.0
    delta: 1.0e-5
eval:
  every: 30
  shared_test: null       # a test set only the evaluator silo holds; null: every silo's own, pooled from sums
  evaluator: 0
checkpoint:
  every: 100
comm:
  timeout_s: 60
output:
  dir: runs/local
  log_every: 50
