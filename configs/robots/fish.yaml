# Soft fish tail: 115 mm, two chambers (sections), key points 38 mm apart along the tail.
name: fish
sections_m: [0.0575, 0.0575]
length_m: 0.115
diameter_m: 0.025
keypoints:
  - {name: p1, s_m: 0.038}
  - {name: p2, s_m: 0.076}
  - {name: p3, s_m: 0.114}
color_rgb: [0.95, 0.75, 0.35]
motion:
  kind: strokes            # planar tail strokes; periods are stroke periods
  periods_s: [0.8, 0.8]
  max_curvature: [8.0, 8.0]
