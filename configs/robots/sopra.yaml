# SoPrA: two 135 mm pneumatic segments, key points at both segment ends.
name: sopra
sections_m: [0.135, 0.135]
length_m: 0.270
diameter_m: 0.045
keypoints:
  - {name: p1, s_m: 0.135}
  - {name: p2, s_m: 0.270}
color_rgb: [0.90, 0.90, 0.92]
motion:
  kind: random             # smooth random actuation; periods are correlation times
  periods_s: [2.0, 2.0]
  max_curvature: [6.0, 6.0]
