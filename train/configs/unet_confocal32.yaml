# The shipped U-Net (nlosnet/zoo/unet_confocal32): confocal 32x32 scans of a 1 m wall,
# 256 bins of 1 cm, objects in z = [0.3, 1.2] m. Same 12000 training scenes, augmentation and
# 29-minute budget as the shipped physics model (train/configs/physics_confocal32.yaml): the
# default train split plus 2000 scenes rendered with --seed 1, 3000 with --seed 2 from
# data_gen/configs/generic_train.yaml and 6000 with --seed 3. One photon-budget realisation
# per scene is drawn once and its normalised counts cached (data.cache: 1, about 4 min of the
# budget); 11 epochs then fill the budget on 2 cores (28 min measured), so the cosine
# schedule runs to its end.
model:
  family: unet
  options: {encoder: spatial, depth_bins: 64, evidence: true}
data:
  train: [data/default_train.h5, data/seed1_train.h5, data/generic2_train.h5,
         data/seed3_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
  transpose: true
  cache: 1
optim: {lr: 2.0e-3, batch_size: 16, epochs: 11, patience: 50, time_budget_min: 29}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
