# The shipped default (nlosnet/zoo/physics_confocal32): LCT of the transient on 4 cm bins ->
# 45 depth planes (the LCT's own 2 cm depth resolution) -> 2-D U-Net (base 24, BatchNorm,
# folded into the convolutions by onnxruntime). Sized for the 10 ms onnxruntime budget of
# issue 6 (about 6 ms measured). Data: the default train split (1000 scenes, seed 0) plus 5000
# more rendered with --seed 1 (2000) and --seed 2 (3000) (see nlosnet/zoo/physics_confocal32.json
# "reproduce"); the eight symmetries of the square scan; a cross-entropy on the soft-argmax
# depth distribution beside the masked depth RMSE. Two photon-budget realisations per scene
# are drawn once and their LCTs cached (data.cache: 2, about 5 min of the budget), so a step
# runs only the learned layers: 18-19 epochs of 6000 scenes fill the 29-minute budget on
# 2 cores.
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 24, norm: batch}
data:
  train: [data/default_train.h5, data/seed1_train.h5, data/seed2_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform, redrawn every epoch
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
  transpose: true
  cache: 2                   # photon-budget realisations per scene, drawn once
optim: {lr: 2.0e-3, batch_size: 16, epochs: 22, patience: 40, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
