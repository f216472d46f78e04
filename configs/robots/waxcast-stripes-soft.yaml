# WaxCast with stripes, as an arm without an inextensible backbone: curvature varying along each
# section, sections lengthening as they bend. The refinement fits a shape model for that (README,
# "Refinement"); render such an arm with `voke sim dataset --curvature-variation 1.2
# --gravity-sag 5 --lengthening 0.1`.
name: waxcast-stripes-soft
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
shape_model:
  kind: linear          # curvature linear in arc length along each section
  segments: 4           # constant-curvature sub-segments that carry it
  variation_prior: 0.01 # px^2 m^2: keeps the variation near zero where the masks say little
  lengthening: 0.1      # a section is 10 % longer when bent to its max_curvature
  gravity_sag: 5.0      # 1/m of bending towards base -z per m of arm beyond (as --gravity-sag 5)
