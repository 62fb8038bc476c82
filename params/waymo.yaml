# Waymo front camera (1920x1280, f ~2060 px): camera height and pitch as calibrated in the GVDepth paper (Table of camera setups).
# Pitch is in radians, negative when the camera looks down (-0.331°).
gvdepth_node:
  ros__parameters:
    camera_height: 2.145
    camera_pitch: -0.005777
