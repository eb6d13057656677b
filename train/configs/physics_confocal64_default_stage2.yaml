# A second stage of the 64 x 64 model from the default (train/configs/
# physics_confocal64_default.yaml, runs/p64d): its weights fine-tuned on 800 fresh scenes of
# both draws at 64 x 64 (400 of the default draw, seed 35; 400 of the broad draw, the
# shipped 64 x 64 model's own, seed 36) beside the first stage's 1250, with the default's
# sensor, at half the first stage's learning rate, in a 25-minute budget on 2 cores
# (docs/model_history.md, "A second stage for the 64 x 64 model from the default").
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 400 --split train \
#       --seed 36 --out data/broad64_36_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/default64_train.yaml --n 400 --split train \
#       --seed 35 --out data/default64_35_train.h5 --workers 2
#   nlosnet train --config train/configs/physics_confocal64_default_stage2.yaml --out runs/p64d2
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: runs/p64d/best.pt
data:
  train: [data/default64_35_train.h5, data/broad64_36_train.h5, data/default64_31_train.h5,
          data/generic64_32_train.h5]
  val: data/default64_33_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  flips: true
  transpose: true
  cache: 2
optim: {lr: 1.0e-4, batch_size: 16, epochs: 60, patience: 60, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_ce: 0.03, depth_norm: rmse}
seed: 0
threads: 2
