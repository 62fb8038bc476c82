# KITTI (1242x375, f ~721 px): camera height and pitch as calibrated in the GVDepth paper (Table of camera setups).
# Pitch is in radians, negative when the camera looks down (-0.664°).
gvdepth_node:
  ros__parameters:
    camera_height: 1.659
    camera_pitch: -0.011589
    # KITTI's images are rectified already; converters keep R_rect_00 in CameraInfo.r: take P, apply no R
    rectified_input: true
