# NOT SHIPPED (docs/model_history.md, "Painted plates"): the second painted fine-tuning of
# the shipped default (nlosnet/zoo/physics_confocal32) from its weights (model.init), on the
# 3000 painted scenes of data_gen/configs/paint_train.yaml plus 1500 signs sized as real ones
# (data_gen/configs/sign_train.yaml: plates of 0.25 m and more, letters of 40-80 % of their
# shorter side); the checkpoint chosen on the sign draw's validation split; 20 epochs on a
# cosine schedule fitted to a 15-minute budget on 2 cores. Data (about 50 min):
#   nlosnet data-gen --config data_gen/configs/paint_train.yaml --n 3000 --split train \
#       --seed 11 --out data/paint11_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/sign_train.yaml --n 1500 --split train \
#       --seed 13 --out data/sign13_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/sign_train.yaml --n 200 --split val \
#       --seed 14 --out data/sign14_val.h5 --workers 2
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32.pt
data:
  train: [data/paint11_train.h5, data/sign13_train.h5]
  val: data/sign14_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 1.0]
  flips: true
  transpose: true
  cache: 2
optim: {lr: 3.0e-4, batch_size: 16, epochs: 20, patience: 20, time_budget_min: 15,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.03}
seed: 0
threads: 2
