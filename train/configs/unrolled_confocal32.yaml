# The unrolled model (3 data-consistency steps with the LCT model and its adjoint,
# learned regularisers), same data and time budget as the shipped U-Net (issue 5).
model:
  family: unrolled
  options: {iterations: 3, planes: 32, time_binning: 4}
data:
  train: data/default_train.h5
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
optim: {lr: 2.0e-3, batch_size: 16, epochs: 18, patience: 30, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse}
seed: 0
threads: 2
