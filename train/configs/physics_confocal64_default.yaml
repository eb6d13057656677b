# NOT SHIPPED (docs/model_history.md, "A 64 x 64 model from the default"): it wins on
# the hand-placed validation set and loses on both random draws' validation splits.
# A 64 x 64 model from the shipped default's weights: nlosnet/zoo/physics_confocal32 (its
# second stage; model.init_scan: the same wall, bins and volume at twice the scan
# density; the network is fully convolutional and its LCT parameter-free) fine-tuned on
# 1250 scenes of the default's own mix rendered at 64 x 64 (1000 of the default draw,
# data_gen/configs/default64_train.yaml, and 250 of the generic draw,
# data_gen/configs/generic64_train.yaml), with the default's sensor (no timing tail, no
# empty borders, backgrounds up to the signal), Adam at 2e-4 on a cosine schedule fitted to
# a 25-minute budget on 2 cores.
#   nlosnet data-gen --config data_gen/configs/default64_train.yaml --n 120 --split val \
#       --seed 33 --out data/default64_33_val.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/default64_train.yaml --n 1000 --split train \
#       --seed 31 --out data/default64_31_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/generic64_train.yaml --n 250 --split train \
#       --seed 32 --out data/generic64_32_train.h5 --workers 2
#   nlosnet train --config train/configs/physics_confocal64_default.yaml --out runs/p64d
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32.pt
  init_scan: true
data:
  train: [data/default64_31_train.h5, data/generic64_32_train.h5]
  val: data/default64_33_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  flips: true
  transpose: true
  cache: 2
optim: {lr: 2.0e-4, batch_size: 16, epochs: 60, patience: 60, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_ce: 0.03, depth_norm: rmse}
seed: 0
threads: 2
