# The default configuration (docs/concepts.md) on a 64 x 64 scan of the same 1 m wall, 256
# bins of 1 cm: the default draw of scenes at the Stanford captures' scan density. With
# generic64_train.yaml, the default's own mix (its second stage had 2500 + 1000 scenes; here
# 1000 + 250) at 64 x 64: the data of train/configs/physics_confocal64_default.yaml.
#   nlosnet data-gen --config data_gen/configs/default64_train.yaml --n 120 --split val \
#       --seed 33 --out data/default64_33_val.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/default64_train.yaml --n 1000 --split train \
#       --seed 31 --out data/default64_31_train.h5 --workers 2
capture:
  n_points: 64
