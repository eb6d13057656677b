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
