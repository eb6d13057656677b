# NOT SHIPPED (docs/model_history.md, "The default's second stage"): fine-tuning of the
# default's first stage (train/configs/physics_confocal32.yaml, run into runs/physics) from
# its weights (model.init) for captures nlosnet infer shrinks and pads (docs/concepts.md,
# "Signal past a model's window"): the real S-U and outdoor S are served so, and the
# default, trained on full scans only, is off by centimetres on the S-U. New scenes of the
# default's own draw (2500 of the default configuration, seed 21, and 1000 of
# data_gen/configs/generic_train.yaml, seed 22), half of the samples losing a border of 1-6
# scan points (zero counts, empty ground truth; data.empty_border), and a slow SPAD timing
# tail as the real captures show it (data.tail_m, data.tail_fraction). The default's loss
# and photon budgets; a lower learning rate; the cosine schedule fitted to 22 minutes on 2
# cores; chosen on the default draw's validation split. The second run of that entry: this
# file without the tail keys, lr 5e-5, 20 epochs in a 15-minute budget. Both runs started
# from nlosnet/zoo/physics_confocal32.pt as committed at a26524d (the first stage; the zoo
# file now holds the second stage), the same weights as runs/physics/best.pt:
#   mkdir -p runs/physics && git show a26524d:nlosnet/zoo/physics_confocal32.pt \
#       > runs/physics/best.pt
# Data (about 23 min on 2 cores):
#   nlosnet data-gen --n 2500 --split train --seed 21 --out data/seed21_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/generic_train.yaml --n 1000 --split train \
#       --seed 22 --out data/generic22_train.h5 --workers 2
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: runs/physics/best.pt
data:
  train: [data/seed21_train.h5, data/generic22_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  tail_m: [0.02, 0.10]
  tail_fraction: [0.0, 0.4]
  empty_border: 0.5
  empty_border_max: 6
  flips: true
  transpose: true
  cache: 2
optim: {lr: 2.0e-4, batch_size: 16, epochs: 40, patience: 40, time_budget_min: 22,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
