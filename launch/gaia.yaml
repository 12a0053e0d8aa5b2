# FADNet trained by DFL on Gaia (11 AWS regions), the paper's main setting, full-size input.
# Run:  launch/run.sh launch/gaia.yaml   (or: make gaia)
topology:
  name: gaia
  overlay: ring
links:
  mode: emulate
  access_up_gbps: 10.0
  access_dn_gbps: 10.0
  core_gbps: 1.0
  compute_ms: null        # null: measure each silo's CPU time per local step
model:
  name: fadnet
  norm: group            # GroupNorm: no statistics to disagree between silos
data:
  format: synth           # or dronet / npz / sim with root pointing at real recordings
  root: data/synth-200-11
  input_size: 200
  channels: 1
  partition: by_sequence
  synth_frames: 500
train:
  rounds: 3000
  local_steps: 1
  batch_size: 32
  lr: 0.001
  decay: cosine           # warm up for 5% of the rounds, then cosine down to 0
  warmup: 0.05
  # on real recordings add the augmentation of launch/real.yaml (flip, brightness, contrast)
  seed: 0
eval:
  every: 100
checkpoint:
  every: 100
comm:
  timeout_s: 30
output:
  dir: runs/gaia
