# Training settings for real recordings: the base config of the comparison table on real frames
# (python -m dfl.experiments table --format dronet|npz|sim), chosen on a validation split carved
# from the HMB_3 training sequences (README: Training a good federated model). Point data.root at
# your own recordings:  dfl run launch/real.yaml --set data.root=MY_DRIVES
topology:
  name: gaia
  overlay: ring
links:
  mode: emulate
  compute_ms: null
model:
  name: fadnet
  norm: group             # GroupNorm: no statistics to disagree between silos
data:
  format: dronet
  root: ../shared/data/udacity_hmb3_dev
  input_size: 64
  channels: 1
  partition: by_sequence
train:
  rounds: 600
  batch_size: 32
  lr: 0.002
  decay: cosine           # warm up for 5% of the rounds, then cosine down to 0
  warmup: 0.05
  optimizer_state: reset  # DFL: Adam's moments cleared after every exchange (CLL and SFL have none to clear)
  augment:                # the same in CLL, SFL and DFL
    flip: true            # mirror, angle negated
    brightness: 0.2
    contrast: 0.2
eval:
  every: 30
checkpoint:
  every: 100
comm:
  timeout_s: 60
output:
  dir: runs/real
  log_every: 50
