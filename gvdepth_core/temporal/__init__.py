"""Depth over time: each frame's prediction fused with the frames before it through the camera's own motion.

Small layers, as a depth filter is usually written (REMODE, SVO): the forward warp of a depth map into another
pose (``forward_warp``), motion stereo along epipolar lines within the prediction's band (``motion_stereo``), the
camera's motion from the images alone with its scale from the ground plane (``visual_motion``), and the per-pixel
filter that ties them together (``depth_filter``). numpy and OpenCV only: this runs on the node's inference path.
"""
