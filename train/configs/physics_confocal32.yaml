# The shipped default (nlosnet/zoo/physics_confocal32): learned temporal features -> LCT ->
# 2-D U-Net, trained on the same data within the same 29-minute budget as the U-Net and the
# unrolled model (issue 5); 24 epochs take about 27 min on 2 cores.
model:
  family: physics
  options: {features: 1, planes: 32, time_binning: 4, base: 24}
data:
  train: data/default_train.h5
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
optim: {lr: 2.0e-3, batch_size: 16, epochs: 24, patience: 30, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse}
seed: 0
threads: 2
