# The draw of nlosnet/zoo/physics_confocal64 (the 64 x 64 model): the scenes of
# broad_train.yaml (the generic families, flat planes, partial objects, occluded back
# panels, back walls, albedos down to 0.1) on a 64 x 64 scan of the same 1 m wall, 256
# bins of 1 cm (docs/concepts.md, default geometry, with n_points 64).
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 1400 --split train \
#       --seed 6 --out data/broad64_6_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/broad64_train.yaml --n 120 --split val \
#       --seed 7 --out data/broad64_7_val.h5 --workers 2
capture:
  n_points: 64
scenes:
  families: [rect, letter, digit, cube, sphere, cylinder, plane, mesh, polygon, blob]
  held_out: [digit, mesh]
  albedo: [0.1, 1.0]
  flat_probability: 0.4
  partial_probability: 0.15
  layer_probability: 0.25
  back_wall_probability: 0.15
