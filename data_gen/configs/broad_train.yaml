# The fine-tuning draw of the shipped default (nlosnet/zoo/physics_confocal32): the generic
# families of generic_train.yaml, and the draw widened where scenes met outside training
# differ from the default one: albedos down to 0.1; 40 % of the planar objects facing the
# wall exactly (no tilt); 15 % of the objects overhanging a side of the volume (partial
# objects: the ground truth holds the part inside); a quarter of the scenes with a large
# panel 5-30 cm behind the objects (an occluded background: depth is the nearer surface);
# 15 % with a wall behind the hidden volume (clutter, not in the ground truth).
#   nlosnet data-gen --config data_gen/configs/broad_train.yaml --n 4000 --split train \
#       --seed 4 --out data/broad4_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/broad_train.yaml --n 300 --split val \
#       --seed 5 --out data/broad5_val.h5 --workers 2
scenes:
  families: [rect, letter, digit, cube, sphere, cylinder, plane, mesh, polygon, blob]
  held_out: [digit, mesh]
  albedo: [0.1, 1.0]
  flat_probability: 0.4
  partial_probability: 0.15
  layer_probability: 0.25
  back_wall_probability: 0.15
