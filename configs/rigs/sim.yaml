# The simulated rig: two 640x480 cameras with a 60 degree horizontal field of view, 90 degrees
# apart around the robot, about 0.55 m from it and 0.6 m from the tag board, looking down 25 degrees.
# Intrinsics follow OpenCV (the centre of the top-left pixel is (0, 0)).
name: sim
cameras:
  - name: cam0
    source: sim
    image_size: [640, 480]
    intrinsics: {fx: 554.256, fy: 554.256, cx: 319.5, cy: 239.5, dist: [0.0, 0.0, 0.0, 0.0, 0.0]}
    sim_pose: {position_m: [0.3525, -0.3525, 0.3724], look_at_m: [0.0, 0.0, 0.14], up: [0.0, 0.0, 1.0]}
  - name: cam1
    source: sim
    image_size: [640, 480]
    intrinsics: {fx: 554.256, fy: 554.256, cx: 319.5, cy: 239.5, dist: [0.0, 0.0, 0.0, 0.0, 0.0]}
    sim_pose: {position_m: [0.3525, 0.3525, 0.3724], look_at_m: [0.0, 0.0, 0.14], up: [0.0, 0.0, 1.0]}
