# FADNet trained by DFL on Gaia from the FADNet authors' own Carla release, the paper's setting:
#   data/driving_carla/gaia/train/0.npz ... 10.npz   one archive per silo: archive i is silo i
#   data/driving_carla/gaia/train/train.npz           the pooled copy (skipped, with a warning)
#   data/driving_carla/gaia/test/test.npz             the test set
# Each archive holds `imgs` (200x200 grayscale crops) and `ground_truths` (radians).
# Run:  dfl run launch/carla.yaml        Gazebo: dfl run launch/gazebo.yaml
# NWS (22 silos):  --set topology.name=nws --set data.root=data/driving_carla/nws
topology:
  name: gaia
  overlay: ring
links:
  mode: emulate
  compute_ms: null        # null: measure each silo's CPU time per local step
model:
  name: fadnet
  norm: group             # GroupNorm: no statistics to disagree between silos
data:
  format: npz
  root: data/driving_carla/gaia
  train: train
  test: test
  input_size: 200         # the release's crop; smaller inputs resize the crops
  channels: 1             # the release is grayscale
  partition: by_sequence  # one archive per silo, in numeric order
train:
  rounds: 3000
  local_steps: 1
  batch_size: 32
  lr: 0.001
  decay: cosine           # warm up for 5% of the rounds, then cosine down to 0
  warmup: 0.05
  augment:
    flip: true            # mirror, angle negated
  seed: 0
eval:
  every: 100
  max_frames: 2000        # an even thinning of test.npz per evaluation; null scores all of it
checkpoint:
  every: 100
comm:
  timeout_s: 60
output:
  dir: runs/carla
  log_every: 50
