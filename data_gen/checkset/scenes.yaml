# The independent check set: hand-placed scenes, written here and rendered with data_gen's
# renderer, sharing nothing with the training generator's random scene draw (no family,
# size, placement or count is drawn). Each scene states what its depth should be.
# Positions are metres in the wall frame (x right, y up, z away from the wall); `size` is
# the side of a rect or plane, a glyph's height, a cube's edges, a sphere's diameter, a
# cylinder's height; `rotation` is [yaw, pitch, roll] in degrees. The capture and the
# hidden volume come from the geometry it is rendered at (`nlosnet checkset --help`).
scenes:
  - name: plane_0.40
    depth: "fronto-parallel plane at 0.40 m"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 0.40], albedo: 0.8}]
  - name: plane_0.55
    depth: "fronto-parallel plane at 0.55 m"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 0.55], albedo: 0.8}]
  - name: plane_0.70
    depth: "fronto-parallel plane at 0.70 m"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 0.70], albedo: 0.8}]
  - name: plane_0.85
    depth: "fronto-parallel plane at 0.85 m"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 0.85], albedo: 0.8}]
  - name: plane_1.00
    depth: "fronto-parallel plane at 1.00 m"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 1.00], albedo: 0.8}]
  - name: plane_off_centre
    depth: "fronto-parallel plane at 0.65 m, near the wall's edge"
    objects: [{shape: rect, size: 0.3, position: [0.3, -0.28, 0.65], albedo: 0.8}]
  - name: two_albedos
    depth: "two planes at 0.75 m, albedo 0.3 and 1.0"
    objects:
      - {shape: rect, size: 0.25, position: [-0.2, 0.1, 0.75], albedo: 0.3}
      - {shape: rect, size: 0.25, position: [0.2, -0.1, 0.75], albedo: 1.0}
  - name: plane_yaw_30
    depth: "plane through 0.70 m, turned 30 degrees about y (depth 0.58-0.82 m)"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 0.70], rotation: [30, 0, 0],
               albedo: 0.8}]
  - name: plane_pitch_45
    depth: "plane through 0.80 m, tilted 45 degrees about x (depth 0.66-0.94 m)"
    objects: [{shape: rect, size: 0.4, position: [0.0, 0.0, 0.80], rotation: [0, 45, 0],
               albedo: 0.8}]
  - name: steps
    depth: "three strips at 0.50, 0.65 and 0.80 m"
    objects:
      - {shape: rect, size: [0.2, 0.5], position: [-0.25, 0.0, 0.50], albedo: 0.8}
      - {shape: rect, size: [0.2, 0.5], position: [0.0, 0.0, 0.65], albedo: 0.8}
      - {shape: rect, size: [0.2, 0.5], position: [0.25, 0.0, 0.80], albedo: 0.8}
  - name: letter_K
    depth: "a K 0.45 m tall at 0.60 m"
    objects: [{shape: letter, char: K, size: 0.45, position: [0.0, 0.0, 0.60], albedo: 0.9}]
  - name: digit_5
    depth: "a 5 0.45 m tall at 0.90 m"
    objects: [{shape: digit, char: "5", size: 0.45, position: [0.0, 0.0, 0.90], albedo: 0.9}]
  - name: sphere
    depth: "a sphere 0.35 m across, nearest point at 0.53 m"
    objects: [{shape: sphere, size: 0.35, position: [0.0, 0.0, 0.70], albedo: 0.8}]
  - name: rotated_cube
    depth: "a 0.25 m cube centred at 0.75 m, turned on all three axes"
    objects: [{shape: cube, size: 0.25, position: [0.0, 0.0, 0.75], rotation: [35, 25, 15],
               albedo: 0.8}]
  - name: cylinder
    depth: "an upright cylinder 0.45 m tall, 0.22 m across, axis at 0.80 m"
    objects: [{shape: cylinder, size: 0.45, position: [0.0, 0.0, 0.80], albedo: 0.8}]
  - name: occluder
    depth: "a 0.2 m plane at 0.50 m in front of a 0.7 m plane at 0.95 m (depth is the nearer)"
    objects:
      - {shape: rect, size: 0.2, position: [0.05, 0.05, 0.50], albedo: 0.8}
      - {shape: rect, size: 0.7, position: [0.0, 0.0, 0.95], albedo: 0.8}
  - name: several
    depth: "a T at 0.50 m, a sphere nearest at 0.72 m, a plane at 1.05 m"
    objects:
      - {shape: letter, char: T, size: 0.3, position: [-0.22, 0.15, 0.50], albedo: 0.9}
      - {shape: sphere, size: 0.2, position: [0.22, 0.2, 0.82], albedo: 0.7}
      - {shape: rect, size: 0.3, position: [0.1, -0.25, 1.05], albedo: 0.6}
  - name: back_wall
    depth: "a plane at 0.60 m with a wall behind the hidden volume"
    objects: [{shape: rect, size: 0.35, position: [0.0, 0.0, 0.60], albedo: 0.8}]
    clutter: {back_wall: true, albedo: 0.5}
  - name: partial_plane
    depth: "a fronto-parallel plane at 0.60 m, a third of it beyond the wall's left edge"
    objects: [{shape: rect, size: 0.36, position: [-0.44, 0.05, 0.60], albedo: 0.8}]
  - name: partial_cube
    depth: "a 0.3 m cube at 0.80 m, turned 20 degrees, cut by the top of the volume"
    objects: [{shape: cube, size: 0.3, position: [0.05, 0.42, 0.80], rotation: [20, 0, 0],
               albedo: 0.8}]
