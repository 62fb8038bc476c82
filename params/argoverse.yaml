# Argoverse Stereo (2464x2056, f ~3894 px): camera height and pitch as calibrated in the GVDepth paper (Table of camera setups).
# Pitch is in radians, negative when the camera looks down (0.021°).
gvdepth_node:
  ros__parameters:
    camera_height: 1.678
    camera_pitch: 0.000367
