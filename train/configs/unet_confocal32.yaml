# The shipped U-Net (nlosnet/zoo/unet_confocal32): confocal 32x32 scans of a 1 m wall,
# 256 bins of 1 cm, objects in z = [0.3, 1.2] m. Datasets: `nlosnet data-gen` defaults.
model:
  family: unet
  options: {encoder: spatial, depth_bins: 64, evidence: true}
data:
  train: data/default_train.h5
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
optim: {lr: 2.0e-3, batch_size: 16, epochs: 42, patience: 50, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse}
seed: 0
threads: 2
