# Second fine-tuning stage of nlosnet/zoo/physics_confocal32_broad: from the weights of
# the first (physics_confocal32_ft.yaml, model.init), on the same scenes and sensor, with
# half of the samples losing a border of 1-6 scan points (zero counts, empty ground truth;
# data.empty_border): what nlosnet infer hands a model when it shrinks a capture whose
# signal runs past the model's depths and pads its scan (docs/concepts.md, "Signal past a
# model's window"; a model trained on full scans only is biased deep on padded ones). No
# retroreflective samples: nlosnet infer brings retroreflective captures to the diffuse
# fall-off first. A lower learning rate; the cosine schedule fitted to 25 minutes on 2
# cores. Run after the first stage, whose best checkpoint it starts from:
#   nlosnet train --config train/configs/physics_confocal32_ft.yaml --out runs/ft
#   nlosnet train --config train/configs/physics_confocal32_border.yaml --out runs/border
# (the shipped run started from the first stage as shipped before, the same weights).
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: runs/ft/best.pt
data:
  train: data/broad4_train.h5
  val: data/broad5_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 2.0]
  tail_m: [0.02, 0.10]
  tail_fraction: [0.0, 0.4]
  retroreflective: 0.0
  empty_border: 0.5
  empty_border_max: 6
  flips: true
  transpose: true
  cache: 2
optim: {lr: 2.0e-4, batch_size: 16, epochs: 40, patience: 40, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_ce: 0.1, depth_norm: rmse}
seed: 0
threads: 2
