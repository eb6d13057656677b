# Second stage of the shipped default (nlosnet/zoo/physics_confocal32): fine-tuning of the
# first stage (train/configs/physics_confocal32.yaml, run into runs/physics) from its
# weights (model.init), on 3500 new scenes of the first stage's own mix: 2500 of the default
# configuration (seed 21) and 1000 of data_gen/configs/generic_train.yaml (seed 22). The
# same network, sensor and loss; two photon-budget realisations per scene cached; Adam at
# 5e-5 on a cosine schedule fitted to a 15-minute budget on 2 cores (20 epochs of 20-28 s
# after a 104-s cache, 11 min in all on the shipped run); chosen on the default draw's
# validation split, then shipped by the rule of docs/model_history.md ("The default's
# second stage"). Data (about 23 min on 2 cores):
#   nlosnet data-gen --n 2500 --split train --seed 21 --out data/seed21_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/generic_train.yaml --n 1000 --split train \
#       --seed 22 --out data/generic22_train.h5 --workers 2
# Without the first stage's run, its committed weights are the same:
#   mkdir -p runs/physics && git show a26524d:nlosnet/zoo/physics_confocal32.pt \
#       > runs/physics/best.pt
# (the shipped run started from that file).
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
  flips: true
  transpose: true
  cache: 2
optim: {lr: 5.0e-5, batch_size: 16, epochs: 20, patience: 40, time_budget_min: 15,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
