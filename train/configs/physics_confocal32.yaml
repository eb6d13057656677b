# The physics-informed model (learned temporal features -> LCT -> 2-D U-Net), trained
# on the same data within the same time budget as the shipped U-Net (issue 5).
model:
  family: physics
  options: {features: 1, planes: 32, time_binning: 4}
data:
  train: data/default_train.h5
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
optim: {lr: 2.0e-3, batch_size: 16, epochs: 14, patience: 15, time_budget_min: 25}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse}
seed: 0
threads: 2
