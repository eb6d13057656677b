# The default's generic draw (generic_train.yaml) with painted plates: half of the rects and
# planes carry one to three letters of another albedo on their face (scenes.paint_probability,
# data_gen.config._paint), an albedo pattern on a flat surface as on a sign, which uniform
# objects never show. The fine-tuning data of the painted candidate (docs/model_history.md).
#   nlosnet data-gen --config data_gen/configs/paint_train.yaml --n 3000 --split train \
#       --seed 11 --out data/paint11_train.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/paint_train.yaml --n 300 --split val \
#       --seed 12 --out data/paint12_val.h5 --workers 2
scenes:
  families: [rect, letter, digit, cube, sphere, cylinder, plane, mesh, polygon, blob]
  held_out: [digit, mesh]
  paint_probability: 0.5
