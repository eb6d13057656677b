# NOT SHIPPED (docs/model_history.md, "Painted plates"): fine-tuning of the shipped default
# (nlosnet/zoo/physics_confocal32) from its weights
# (model.init) on 3000 scenes of data_gen/configs/paint_train.yaml: the default's generic
# draw with half of the rects and planes painted with letters of another albedo (an albedo
# pattern on a flat surface, as on a sign). The sensor and the loss as the default's; the
# checkpoint chosen on the painted draw's validation split; the cosine schedule fitted to a
# 25-minute budget on 2 cores. Data (about 31 min):
#   nlosnet data-gen --config data_gen/configs/paint_train.yaml --n 300 --split val \
#       --seed 12 --out data/paint12_val.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/paint_train.yaml --n 3000 --split train \
#       --seed 11 --out data/paint11_train.h5 --workers 2
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32.pt
data:
  train: data/paint11_train.h5
  val: data/paint12_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  flips: true
  transpose: true
  cache: 2
optim: {lr: 3.0e-4, batch_size: 16, epochs: 40, patience: 40, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
