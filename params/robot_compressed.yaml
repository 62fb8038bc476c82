# A robot's own camera: JPEG CompressedImage from image_transport, the camera's own (distorted) CameraInfo, and h/θ
# from the robot's description on /tf_static. Start it with the launch file:
#   ros2 launch gvdepth gvdepth.launch.py params_file:=$PWD/params/robot_compressed.yaml \
#       image:=/camera/image_raw camera_info:=/camera/camera_info
# It subscribes to /camera/image_raw/compressed, rectifies each frame to the CameraInfo's P (plumb_bob,
# rational_polynomial or equidistant) and publishes depth/camera_info with the rectified camera.
gvdepth_node:
  ros__parameters:
    image_transport: compressed
    # A frame on the ground under the robot, z up (robot_state_publisher's base_footprint); camera_height and
    # camera_pitch are then read from TF between it and the image's frame_id (needs tf2_msgs: a ROS 2 install).
    ground_frame: base_footprint
