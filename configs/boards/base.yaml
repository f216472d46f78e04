# Tag board around the robot base: six tag36h11 tags (45 mm black square) on the base plane z = 0,
# centred 78 mm from the robot's axis, 60 degrees apart. The board area (260 x 194 mm) fits one A4
# or Letter sheet in landscape: `voke-align board --board configs/boards/base.yaml --out sheet.pdf`.
#
# Base frame: origin on the robot's axis at the board plane, z up along the robot's backbone at
# rest, x and y in the board plane. Tag frame: origin at the tag centre, x to the right and y up
# as the tag is printed upright, z out of the printed side (towards the cameras). center_m and
# rpy_rad (extrinsic x-y-z Euler angles, radians) give the tag frame in the base frame; with
# rpy_rad = [0, 0, 0] a tag lies flat, printed upright when the sheet is viewed with base x to
# the right and base y up. Corner order is the detector's: (-h, -h), (+h, -h), (+h, +h),
# (-h, +h) in tag x/y, h = tag_size_m / 2.
name: base
family: tag36h11
tag_size_m: 0.045
board_size_m: [0.26, 0.194]
tags:
  - {id: 0, center_m: [0.0780, 0.0000, 0.0]}
  - {id: 1, center_m: [0.0390, 0.0675, 0.0]}
  - {id: 2, center_m: [-0.0390, 0.0675, 0.0]}
  - {id: 3, center_m: [-0.0780, 0.0000, 0.0]}
  - {id: 4, center_m: [-0.0390, -0.0675, 0.0]}
  - {id: 5, center_m: [0.0390, -0.0675, 0.0]}
