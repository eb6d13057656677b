# The second stage of nlosnet/zoo/physics_confocal64 (the 64 x 64 model): the first
# stage's weights (train/configs/physics_confocal64.yaml, runs/p64) fine-tuned on 1400
# fresh scenes of the same draw (seed 9; the first stage's were seed 6), with the same
# sensor and borders, at half the first stage's learning rate, in a 25-minute budget on
# 2 cores. Shipped as nlosnet/zoo/physics_confocal64 (docs/model_history.md, "The second
# stage shipped"): better on both validation sets (the training draw's and the hand-placed
# data_gen/checkset/validation.yaml) and the test split, worse on the check set and the S-U
# capture, the reports. The run recorded there started from the first stage as then
# shipped (the same weights as runs/p64/best.pt).
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 120 --split val \
#       --seed 7 --out data/broad64_7_val.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 1400 --split train \
#       --seed 9 --out data/broad64_9_train.h5 --workers 2
#   nlosnet train --config train/configs/physics_confocal64_stage2.yaml --out runs/p64s2
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: runs/p64/best.pt
data:
  train: data/broad64_9_train.h5
  val: data/broad64_7_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 2.0]
  tail_m: [0.02, 0.10]
  tail_fraction: [0.0, 0.4]
  retroreflective: 0.0
  empty_border: 0.5
  empty_border_max: 12
  flips: true
  transpose: true
  cache: 2
optim: {lr: 2.0e-4, batch_size: 16, epochs: 60, patience: 60, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_ce: 0.1, depth_norm: rmse}
seed: 0
threads: 2
