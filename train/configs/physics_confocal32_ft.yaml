# Fine-tuning of the shipped default (nlosnet/zoo/physics_confocal32) from its issue-28
# weights (model.init), on scenes drawn from data_gen/configs/broad_train.yaml (flat planes,
# partial objects, occluded back panels, back walls, low albedos; 4000 train, 300 val) with
# the sensor as real captures show it: a slow timing tail of 2-10 cm of path holding up to
# 40 % of the counts (the Stanford captures: 62-77 mm), backgrounds up to twice the signal,
# and 30 % of the samples retroreflective (docs/concepts.md, materials). The same network
# and options; the slab cross-entropy weighs 0.1 (was 0.03) against the probability mass
# the softmax left on far slabs (docs/concepts.md, depth from a model; a run with the local
# soft argmax, depth_window: 2, stayed at 70-72 mm on validation for 15 epochs where the
# full mean is at 61); two photon-budget realisations per scene cached; the cosine
# schedule fitted to a 25-minute budget on 2 cores. The whole recipe is in
# nlosnet/zoo/physics_confocal32.json "reproduce" (about 35 min of data generation).
model:
  family: physics
  options: {features: 0, planes: 45, time_binning: 4, base: 16, norm: batch, residual: true,
            counts_binning: 4}
  init: nlosnet/zoo/physics_confocal32.pt
data:
  train: data/broad4_train.h5
  val: data/broad5_val.h5
  photons: [100.0, 1.0e+5]
  background: [0.0, 2.0]
  tail_m: [0.02, 0.10]
  tail_fraction: [0.0, 0.4]
  retroreflective: 0.3
  flips: true
  transpose: true
  cache: 2
optim: {lr: 4.0e-4, batch_size: 16, epochs: 60, patience: 60, time_budget_min: 25,
        fit_budget: true, channels_last: true}
loss: {depth: 1.0, albedo: 0.5, mask: 0.3, depth_norm: rmse, depth_ce: 0.1}
seed: 0
threads: 2
