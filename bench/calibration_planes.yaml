# Calibration planes: eleven rects parallel to the wall at depths, sizes and places other
# than the check set's (data_gen/checkset/scenes.yaml), albedo 0.7, for choosing inference
# settings that act on flat surfaces (the depth refinement's options) without looking at
# the check set. Render at a model's geometry:
#   nlosnet checkset --model physics_confocal32 --scenes bench/calibration_planes.yaml \
#       --out data/cal32.h5
# (docs/model_history.md says which choices were made on it.)
scenes:
  - name: cal_plane_0.350
    depth: "fronto-parallel plane at 0.350 m"
    objects: [{shape: rect, size: 0.36, position: [0.05, -0.04, 0.35], albedo: 0.7}]
  - name: cal_plane_0.425
    depth: "fronto-parallel plane at 0.425 m"
    objects: [{shape: rect, size: 0.42, position: [-0.06, 0.05, 0.425], albedo: 0.7}]
  - name: cal_plane_0.500
    depth: "fronto-parallel plane at 0.500 m"
    objects: [{shape: rect, size: 0.3, position: [0.08, 0.07, 0.5], albedo: 0.7}]
  - name: cal_plane_0.575
    depth: "fronto-parallel plane at 0.575 m"
    objects: [{shape: rect, size: 0.45, position: [-0.03, -0.08, 0.575], albedo: 0.7}]
  - name: cal_plane_0.650
    depth: "fronto-parallel plane at 0.650 m"
    objects: [{shape: rect, size: 0.38, position: [0, 0.1, 0.65], albedo: 0.7}]
  - name: cal_plane_0.725
    depth: "fronto-parallel plane at 0.725 m"
    objects: [{shape: rect, size: 0.33, position: [0.1, 0, 0.725], albedo: 0.7}]
  - name: cal_plane_0.800
    depth: "fronto-parallel plane at 0.800 m"
    objects: [{shape: rect, size: 0.44, position: [-0.1, -0.02, 0.8], albedo: 0.7}]
  - name: cal_plane_0.875
    depth: "fronto-parallel plane at 0.875 m"
    objects: [{shape: rect, size: 0.4, position: [0.04, 0.04, 0.875], albedo: 0.7}]
  - name: cal_plane_0.950
    depth: "fronto-parallel plane at 0.950 m"
    objects: [{shape: rect, size: 0.35, position: [-0.05, 0.08, 0.95], albedo: 0.7}]
  - name: cal_plane_1.025
    depth: "fronto-parallel plane at 1.025 m"
    objects: [{shape: rect, size: 0.46, position: [0.07, -0.06, 1.025], albedo: 0.7}]
  - name: cal_plane_1.100
    depth: "fronto-parallel plane at 1.100 m"
    objects: [{shape: rect, size: 0.4, position: [0, 0, 1.1], albedo: 0.7}]
