# data_gen/configs/generic_train.yaml (the default draw with the generic polygon and blob
# families) on a 64 x 64 scan of the same 1 m wall, 256 bins of 1 cm.
#   nlosnet data-gen --config data_gen/configs/generic64_train.yaml --n 250 --split train \
#       --seed 32 --out data/generic64_32_train.h5 --workers 2
capture:
  n_points: 64
scenes:
  families: [rect, letter, digit, cube, sphere, cylinder, plane, mesh, polygon, blob]
  held_out: [digit, mesh]
