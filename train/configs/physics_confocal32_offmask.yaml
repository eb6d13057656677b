# NOT SHIPPED (docs/model_history.md, "Albedo off the mask"): the third painted fine-tuning
# (physics_confocal32_mixed.yaml: the same data, from the shipped default's weights) with
# loss.albedo_off, the albedo pulled to 0 off the true mask where the shipped models leave
# a haze; 10 epochs on a cosine schedule (what the mixed run's 13-minute budget fitted).
# Data: those of physics_confocal32_mixed.yaml.
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32.pt
data:
  train: [data/paint11_train.h5, data/sign13_train.h5, data/seed15_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  flips: true
  transpose: true
  cache: 2
optim: {lr: 3.0e-4, batch_size: 16, epochs: 10, patience: 20, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03, albedo_off: 0.5}
seed: 0
threads: 2
