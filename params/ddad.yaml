# DDAD front camera (1936x1216, f ~2180 px): camera height and pitch as calibrated in the GVDepth paper (Table of camera setups).
# Pitch is in radians, negative when the camera looks down (-0.519°).
gvdepth_node:
  ros__parameters:
    camera_height: 1.459
    camera_pitch: -0.009058
