# WaxCast with black stripes perpendicular to the backbone (helps the masks show bending).
name: waxcast-stripes
sections_m: [0.110, 0.110, 0.110]
length_m: 0.335
diameter_m: 0.040
keypoints:
  - {name: p1, s_m: 0.110}
  - {name: p2, s_m: 0.220}
  - {name: p3, s_m: 0.330}
color_rgb: [0.92, 0.92, 0.88]
stripes:
  pitch_m: 0.025
  width_m: 0.008
motion:
  kind: circles
  periods_s: [100.0, 10.0, 1.0]
  max_curvature: [5.0, 5.0, 5.0]
