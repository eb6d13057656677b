# nlosnet/zoo/physics_confocal64: the network of physics_confocal32_broad on a 64 x 64 scan
# of the same 1 m wall (256 bins of 1 cm, depths 0.3-1.2 m), for captures scanned at 64 x 64
# (the Stanford captures) served at full resolution. The network is fully convolutional and
# its LCT parameter-free, so it starts from the 32 x 32 broad model's weights
# (model.init_scan: the same wall, bins and volume, another scan density) and is fine-tuned
# on scenes of the broad draw rendered at 64 x 64 (data_gen/configs/broad64_train.yaml:
# 1400 train, 120 val), with the sensor of physics_confocal32_border.yaml (timing tail,
# background up to twice the signal) and empty borders of 2-12 points (the padding of a
# shrunk capture, at twice the scan density). The cosine schedule fitted to a 25-minute
# budget on 2 cores:
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 120 --split val \
#       --seed 7 --out data/broad64_7_val.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 1400 --split train \
#       --seed 6 --out data/broad64_6_train.h5 --workers 2
#   nlosnet train --config train/configs/physics_confocal64.yaml --out runs/p64
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32_broad.pt
  init_scan: true
data:
  train: data/broad64_6_train.h5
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
optim: {lr: 4.0e-4, batch_size: 16, epochs: 60, patience: 60, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_ce: 0.1, depth_norm: rmse}
seed: 0
threads: 2
