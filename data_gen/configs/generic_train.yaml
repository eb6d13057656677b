# The default configuration (docs/concepts.md) with the two generic, seeded random families
# added to the training draw: `polygon` (random star-shaped planar polygons, concave in
# general) and `blob` (random star-shaped solids with bumps and dents). They stand in for
# shapes no named family covers; digits and meshes stay held out for the test split.
#   nlosnet data-gen --config data_gen/configs/generic_train.yaml --n 3000 --split train \
#       --seed 2 --out data/generic2_train.h5 --workers 2
scenes:
  families: [rect, letter, digit, cube, sphere, cylinder, plane, mesh, polygon, blob]
  held_out: [digit, mesh]
