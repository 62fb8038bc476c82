# DrivingStereo (1762x800, f ~2000 px): camera height and pitch as calibrated in the GVDepth paper (Table of camera setups).
# Pitch is in radians, negative when the camera looks down (-0.561°).
gvdepth_node:
  ros__parameters:
    camera_height: 1.739
    camera_pitch: -0.009791
