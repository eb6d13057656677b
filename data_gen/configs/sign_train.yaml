# Signs sized as real ones: the generic draw with larger objects (0.2-0.7 m), 40 % of the
# planar ones facing the wall exactly, and every rect and plane of 0.25 m or more painted
# with one to three letters of 40-80 % of its shorter side (strokes of 3-9 cm) in another
# albedo (scenes.paint_*; docs/concepts.md, albedo patterns). The second painted fine-tuning
# of docs/model_history.md ("Painted plates").
#   nlosnet data-gen --config data_gen/configs/sign_train.yaml --n 200 --split val \
#       --seed 14 --out data/sign14_val.h5 --workers 2
#   nlosnet data-gen --config data_gen/configs/sign_train.yaml --n 1500 --split train \
#       --seed 13 --out data/sign13_train.h5 --workers 2
scenes:
  families: [rect, letter, digit, cube, sphere, cylinder, plane, mesh, polygon, blob]
  held_out: [digit, mesh]
  size: [0.2, 0.7]
  flat_probability: 0.4
  paint_probability: 1.0
  paint_min_side: 0.25
  paint_glyph: [0.4, 0.8]
