# Template for a new camera setup. Copy, rename and fill in; `gvdepth calibrate` can measure both values.
gvdepth_node:
  ros__parameters:
    # Height of the camera's optical centre above the ground plane, metres.
    camera_height: 1.65
    # Pitch about the camera's x axis, radians; negative looks down (the road appears higher in the image).
    camera_pitch: 0.0
