# NOT SHIPPED (docs/model_history.md, "Painted plates"): the third painted fine-tuning of
# the shipped default (nlosnet/zoo/physics_confocal32) from its weights (model.init): the
# painted and sign scenes of physics_confocal32_sign.yaml with 1500 scenes of the default
# draw kept in (what the second run lost on), the checkpoint chosen on the default draw's
# validation split; 20 epochs on a cosine schedule fitted to a 13-minute budget on 2 cores.
# Data: those of physics_confocal32_sign.yaml, plus (15 min)
#   nlosnet data-gen --n 1500 --split train --seed 15 --out data/seed15_train.h5 --workers 2
#   nlosnet data-gen --n 200 --split val --out data/default_val.h5 --workers 2
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32.pt
data:
  train: [data/paint11_train.h5, data/sign13_train.h5, data/seed15_train.h5]
  val: data/default_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  flips: true
  transpose: true
  cache: 2
optim: {lr: 3.0e-4, batch_size: 16, epochs: 20, patience: 20, time_budget_min: 13,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
