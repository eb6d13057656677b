# The shipped default (nlosnet/zoo/physics_confocal32): the transient summed over 4 bins
# (4 cm) -> its LCT -> 45 depth planes (the LCT's own 2 cm depth resolution) -> 2-D U-Net
# (base 16, BatchNorm folded into the convolutions by onnxruntime, residual blocks), shipped
# with views: 4 (python -m train.ship ... --views 4: the maps are the mean over 4
# symmetries of the scan, the U-Net run on each; about 8 ms in onnxruntime at batch 1, within
# the 10 ms per-capture inference budget). Data: 12000 scenes, the
# default train split (1000, seed 0) plus 2000 rendered with --seed 1, 3000 with --seed 2
# from data_gen/configs/generic_train.yaml (the default draw plus random polygons and blobs)
# and 6000 with --seed 3 (see nlosnet/zoo/physics_confocal32.json "reproduce"); the eight
# symmetries of the square scan; a cross-entropy on the soft-argmax depth distribution
# beside the masked depth RMSE. One photon-budget realisation per scene is drawn once (the
# counts of the 4-bin sums) and its front end cached (data.cache: 1, about 3 min of the
# budget; the clean transients are read a chunk at a time, so 12000 scenes fit in 24 GB),
# so a step runs only the learned layers (NHWC: optim.channels_last); fit_budget shortens
# the cosine schedule after the first epoch to the epochs that fit the 30-minute budget on 2
# cores (at most the 20 of optim.epochs: all 20 fit on the shipped run, 27 min in all).
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
data:
  train: [data/default_train.h5, data/seed1_train.h5, data/generic2_train.h5,
         data/seed3_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]   # per scan point, log-uniform (drawn once per cached realisation)
  background: [0.0, 1.0]     # fraction of the photon budget, uniform over the bins
  flips: true
  transpose: true
  cache: 1                   # photon-budget realisations per scene, drawn once
optim: {lr: 1.2e-3, batch_size: 16, epochs: 20, patience: 40, time_budget_min: 30,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
