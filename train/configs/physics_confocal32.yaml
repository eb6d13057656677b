# The shipped default (nlosnet/zoo/physics_confocal32): LCT of the time-binned transient ->
# 2-D U-Net (BatchNorm, folded into the convolutions by onnxruntime), trained on the same data
# within the same 29-minute budget as the U-Net and the unrolled model (issue 5). Sized for
# the 10 ms onnxruntime budget of issue 6: one LCT on 8 cm bins, no learned-feature LCT;
# 44 epochs take about 27 min on 2 cores.
model:
  family: physics
  options: {features: 0, planes: 32, time_binning: 8, base: 16, norm: batch}
data:
  train: data/default_train.h5
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
optim: {lr: 2.0e-3, batch_size: 16, epochs: 44, patience: 40, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse}
seed: 0
threads: 2
