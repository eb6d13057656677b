# A hand-placed validation set: scenes written like the check set's (scenes.yaml) and
# rendered the same way (`nlosnet checkset --scenes data_gen/checkset/validation.yaml`),
# but other scenes: other plates, depths, angles, glyphs, solids and layouts. It is for
# choosing between runs and settings where the training draw's own validation split,
# drawn by the same generator as the training set, measures fit to that draw and not the
# scenes made another way that the check set reports on (docs/model_history.md, "A second
# stage for the 64 x 64 model"). The check set stays for reporting only.
scenes:
  - name: plane_0.48
    depth: "fronto-parallel plane at 0.48 m"
    objects: [{shape: rect, size: 0.5, position: [-0.05, 0.08, 0.48], albedo: 0.6}]
  - name: plane_0.92
    depth: "fronto-parallel plane at 0.92 m"
    objects: [{shape: rect, size: 0.3, position: [0.12, -0.1, 0.92], albedo: 0.9}]
  - name: plane_yaw_-20
    depth: "plane through 0.62 m, turned -20 degrees about y"
    objects: [{shape: rect, size: 0.45, position: [0.0, 0.0, 0.62], rotation: [-20, 0, 0],
               albedo: 0.7}]
  - name: plane_pitch_30
    depth: "plane through 0.88 m, tilted 30 degrees about x"
    objects: [{shape: rect, size: 0.35, position: [0.05, 0.0, 0.88], rotation: [0, 30, 0],
               albedo: 0.8}]
  - name: letter_A
    depth: "an A 0.4 m tall at 0.72 m"
    objects: [{shape: letter, char: A, size: 0.4, position: [0.0, 0.0, 0.72], albedo: 0.9}]
  - name: digit_3
    depth: "a 3 0.35 m tall at 0.55 m"
    objects: [{shape: digit, char: "3", size: 0.35, position: [0.05, -0.05, 0.55],
               albedo: 0.7}]
  - name: two_letters
    depth: "an L at 0.50 m and a Y at 0.85 m"
    objects:
      - {shape: letter, char: L, size: 0.3, position: [-0.2, 0.0, 0.50], albedo: 0.9}
      - {shape: letter, char: Y, size: 0.3, position: [0.2, 0.0, 0.85], albedo: 0.9}
  - name: sphere_far
    depth: "a sphere 0.28 m across, nearest point at 0.81 m"
    objects: [{shape: sphere, size: 0.28, position: [-0.15, 0.1, 0.95], albedo: 0.8}]
  - name: cube_turned
    depth: "a 0.2 m cube centred at 0.60 m, turned 10 and 40 degrees"
    objects: [{shape: cube, size: 0.2, position: [0.0, 0.0, 0.60], rotation: [10, 40, 0],
               albedo: 0.8}]
  - name: cylinder_near
    depth: "an upright cylinder 0.35 m tall, axis at 0.65 m"
    objects: [{shape: cylinder, size: 0.35, position: [0.15, -0.05, 0.65], albedo: 0.8}]
  - name: occluder_far
    depth: "a 0.25 m plane at 0.62 m in front of a 0.6 m plane at 1.08 m (depth is the nearer)"
    objects:
      - {shape: rect, size: 0.25, position: [-0.1, 0.0, 0.62], albedo: 0.8}
      - {shape: rect, size: 0.6, position: [0.0, 0.05, 1.08], albedo: 0.7}
  - name: occluder_letter
    depth: "an H at 0.45 m in front of a 0.55 m plane at 0.80 m (depth is the nearer)"
    objects:
      - {shape: letter, char: H, size: 0.3, position: [0.0, 0.0, 0.45], albedo: 0.9}
      - {shape: rect, size: 0.55, position: [0.0, 0.0, 0.80], albedo: 0.6}
  - name: back_wall_cube
    depth: "a 0.2 m cube at 0.70 m, turned 25 degrees, with a wall behind the hidden volume"
    objects: [{shape: cube, size: 0.2, position: [0.0, 0.0, 0.70], rotation: [25, 0, 0],
               albedo: 0.8}]
    clutter: {back_wall: true, albedo: 0.4}
  - name: partial_plane_low
    depth: "a fronto-parallel plane at 0.75 m, cut by the wall's bottom edge"
    objects: [{shape: rect, size: 0.4, position: [0.1, -0.45, 0.75], albedo: 0.8}]
  - name: partial_sphere
    depth: "a sphere 0.3 m across at 0.70 m, part of it beyond the wall's right edge"
    objects: [{shape: sphere, size: 0.3, position: [0.45, 0.1, 0.70], albedo: 0.8}]
  - name: several_far
    depth: "a 7 at 0.65 m, a plane at 0.45 m, a cube near 1.0 m"
    objects:
      - {shape: digit, char: "7", size: 0.3, position: [0.2, 0.15, 0.65], albedo: 0.9}
      - {shape: rect, size: 0.25, position: [-0.25, -0.1, 0.45], albedo: 0.7}
      - {shape: cube, size: 0.15, position: [0.0, -0.3, 1.0], rotation: [30, 0, 0],
         albedo: 0.8}
  - name: two_strips
    depth: "two strips at 0.55 and 0.95 m"
    objects:
      - {shape: rect, size: [0.25, 0.45], position: [-0.15, 0.0, 0.55], albedo: 0.8}
      - {shape: rect, size: [0.25, 0.45], position: [0.15, 0.0, 0.95], albedo: 0.8}
  - name: two_albedos_dark
    depth: "two planes at 0.68 m, albedo 0.2 and 0.6"
    objects:
      - {shape: rect, size: 0.3, position: [-0.18, -0.1, 0.68], albedo: 0.2}
      - {shape: rect, size: 0.3, position: [0.18, 0.1, 0.68], albedo: 0.6}
  # A second 18, written after the first 18 had been used once, in the same mix of kinds
  # (docs/model_history.md, "The hand-placed validation set doubled").
  - name: plane_0.62
    depth: "fronto-parallel plane at 0.62 m"
    objects: [{shape: rect, size: 0.4, position: [0.1, 0.05, 0.62], albedo: 0.75}]
  - name: plane_1.05
    depth: "fronto-parallel plane at 1.05 m"
    objects: [{shape: rect, size: 0.55, position: [-0.08, -0.05, 1.05], albedo: 0.85}]
  - name: plane_yaw_35
    depth: "plane through 0.75 m, turned 35 degrees about y"
    objects: [{shape: rect, size: 0.4, position: [0.05, 0.05, 0.75], rotation: [35, 0, 0],
               albedo: 0.8}]
  - name: plane_pitch_-15
    depth: "plane through 0.52 m, tilted -15 degrees about x"
    objects: [{shape: rect, size: 0.4, position: [-0.05, 0.05, 0.52], rotation: [0, -15, 0],
               albedo: 0.7}]
  - name: letter_R
    depth: "an R 0.45 m tall at 0.60 m"
    objects: [{shape: letter, char: R, size: 0.45, position: [0.05, 0.05, 0.60], albedo: 0.85}]
  - name: digit_8
    depth: "an 8 0.4 m tall at 0.90 m"
    objects: [{shape: digit, char: "8", size: 0.4, position: [-0.05, 0.0, 0.90],
               albedo: 0.8}]
  - name: two_letters_close
    depth: "an N at 0.70 m and an E at 0.78 m"
    objects:
      - {shape: letter, char: N, size: 0.3, position: [-0.18, 0.05, 0.70], albedo: 0.8}
      - {shape: letter, char: E, size: 0.3, position: [0.18, -0.05, 0.78], albedo: 0.8}
  - name: sphere_near
    depth: "a sphere 0.24 m across, nearest point at 0.43 m"
    objects: [{shape: sphere, size: 0.24, position: [0.1, -0.1, 0.55], albedo: 0.8}]
  - name: cube_small_far
    depth: "a 0.15 m cube centred at 0.95 m, turned 20 and 15 degrees"
    objects: [{shape: cube, size: 0.15, position: [-0.1, 0.1, 0.95], rotation: [20, 15, 0],
               albedo: 0.9}]
  - name: cylinder_far
    depth: "an upright cylinder 0.4 m tall, axis at 0.90 m"
    objects: [{shape: cylinder, size: 0.4, position: [-0.1, 0.0, 0.90], albedo: 0.8}]
  - name: occluder_offset
    depth: "a 0.2 m plane at 0.50 m in front of a 0.5 m plane at 0.75 m (depth is the nearer)"
    objects:
      - {shape: rect, size: 0.2, position: [0.12, -0.08, 0.50], albedo: 0.8}
      - {shape: rect, size: 0.5, position: [0.0, 0.0, 0.75], albedo: 0.7}
  - name: occluder_cube
    depth: "a 0.18 m cube at 0.55 m in front of a 0.6 m plane at 0.95 m (depth is the nearer)"
    objects:
      - {shape: cube, size: 0.18, position: [-0.05, 0.05, 0.55], rotation: [15, 0, 0],
         albedo: 0.8}
      - {shape: rect, size: 0.6, position: [0.0, 0.0, 0.95], albedo: 0.6}
  - name: back_wall_letter
    depth: "a T 0.35 m tall at 0.65 m with a wall behind the hidden volume"
    objects: [{shape: letter, char: T, size: 0.35, position: [0.0, 0.05, 0.65], albedo: 0.9}]
    clutter: {back_wall: true, albedo: 0.5}
  - name: partial_plane_left
    depth: "a fronto-parallel plane at 0.58 m, cut by the wall's left edge"
    objects: [{shape: rect, size: 0.35, position: [-0.46, 0.05, 0.58], albedo: 0.8}]
  - name: partial_cube_top
    depth: "a 0.25 m cube at 0.80 m, part of it beyond the wall's top edge"
    objects: [{shape: cube, size: 0.25, position: [0.05, 0.45, 0.80], rotation: [20, 0, 0],
               albedo: 0.8}]
  - name: several_near
    depth: "a P at 0.45 m, a sphere near 0.75 m, a plane at 0.60 m"
    objects:
      - {shape: letter, char: P, size: 0.25, position: [-0.2, 0.15, 0.45], albedo: 0.9}
      - {shape: sphere, size: 0.2, position: [0.2, 0.15, 0.85], albedo: 0.8}
      - {shape: rect, size: 0.22, position: [0.0, -0.25, 0.60], albedo: 0.7}
  - name: step_pair
    depth: "two abutting plates at 0.60 and 0.66 m"
    objects:
      - {shape: rect, size: [0.2, 0.4], position: [-0.1, 0.0, 0.60], albedo: 0.8}
      - {shape: rect, size: [0.2, 0.4], position: [0.1, 0.0, 0.66], albedo: 0.8}
  - name: two_albedos_bright
    depth: "two planes at 0.85 m, albedo 0.4 and 0.95"
    objects:
      - {shape: rect, size: 0.28, position: [-0.17, 0.08, 0.85], albedo: 0.4}
      - {shape: rect, size: 0.28, position: [0.17, -0.08, 0.85], albedo: 0.95}
