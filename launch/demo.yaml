# The quick look: 11 silos on Gaia, DroNet-sized FADNet on 64x64 synthetic frames,
# a few minutes on a laptop-class machine. Run:  make demo
topology:
  name: gaia
  overlay: ring
links:
  mode: emulate
  compute_ms: null
model:
  name: fadnet
  norm: group            # GroupNorm: no statistics to disagree between silos
data:
  format: synth
  root: data/synth-64-11
  input_size: 64
  synth_frames: 300
  synth_test_frames: 400
train:
  rounds: 300
  batch_size: 32
  lr: 0.001
  decay: cosine           # warm up for 5% of the rounds, then cosine down to 0
  warmup: 0.05
  # no augmentation: on this synthetic set it slowed the federation (README); launch/real.yaml has it
eval:
  every: 50
checkpoint:
  every: 50
comm:
  timeout_s: 60
output:
  dir: runs/demo
  log_every: 25
