# WaxCast soft arm: three 110 mm constant-curvature segments, a 5 mm rigid tip cap.
# Key points at the three segment ends. Base frame: z along the backbone at rest.
name: waxcast
sections_m: [0.110, 0.110, 0.110]
length_m: 0.335
diameter_m: 0.040
keypoints:
  - {name: p1, s_m: 0.110}
  - {name: p2, s_m: 0.220}
  - {name: p3, s_m: 0.330}
color_rgb: [0.92, 0.92, 0.88]
motion:
  kind: circles            # each segment's bending plane turns with its own period
  periods_s: [100.0, 10.0, 1.0]
  max_curvature: [5.0, 5.0, 5.0]   # 1/m
