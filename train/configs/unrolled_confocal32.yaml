# The unrolled model (3 data-consistency steps with the LCT model and its adjoint,
# learned regularisers), same augmentation and 29-minute budget as the shipped physics
# model, on its 6000 training scenes (the default train split plus --seed 1 and
# --seed 2). It has no parameter-free front end to cache (its steps after the initial LCT
# are learned): an epoch of 6000 scenes took 510-530 s on 2 cores, so the budget holds 4 of
# the 5 scheduled epochs (about 35 min: the budget is checked at the end of each epoch).
model:
  family: unrolled
  options: {iterations: 3, planes: 32, time_binning: 4}
data:
  train: [data/default_train.h5, data/seed1_train.h5, data/seed2_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
  transpose: true
optim: {lr: 2.0e-3, batch_size: 16, epochs: 5, patience: 50, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
