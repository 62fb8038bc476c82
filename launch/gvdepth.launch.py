"""Launch GVDepth: ``ros2 launch gvdepth gvdepth.launch.py params_file:=/path/mine.yaml image:=/camera/image_raw``.

The plain node by default; ``use_lifecycle:=true`` starts the managed node (Nav2's lifecycle), configured and
activated here when ``autostart:=true``, else left unconfigured for a lifecycle manager. Large images need the
Fast DDS profile beside the params files (``fastdds_profile``). Every topic and parameter: docs/node.md.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler, SetEnvironmentVariable
from launch.conditions import IfCondition, UnlessCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition

NODE_NAME = "gvdepth_node"  # the section name of every params file in params/


def generate_launch_description():
    share = FindPackageShare("gvdepth")
    arguments = [
        DeclareLaunchArgument("params_file", default_value=PathJoinSubstitution([share, "params", "kitti.yaml"]),
                              description="node params file (camera_height, camera_pitch, ...; params/template.yaml)"),
        DeclareLaunchArgument("image", default_value="/camera/image_raw", description="the camera's Image topic"),
        DeclareLaunchArgument("camera_info", default_value="/camera/camera_info",
                              description="the camera's CameraInfo topic"),
        DeclareLaunchArgument("odom", default_value="/odom",
                              description="odometry topic (read with use_odometry_pitch: true)"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node and its topics"),
        DeclareLaunchArgument("use_lifecycle", default_value="false",
                              description="start the managed (lifecycle) node instead of the plain one"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="with use_lifecycle: configure and activate at launch"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock (bag replay)"),
        DeclareLaunchArgument("fastdds_profile", default_value=PathJoinSubstitution([share, "params", "fastdds.xml"]),
                              description="Fast DDS profile for large messages"),
    ]
    use_lifecycle = LaunchConfiguration("use_lifecycle")
    common = dict(package="gvdepth", name=NODE_NAME, namespace=LaunchConfiguration("namespace"), output="screen",
                  parameters=[LaunchConfiguration("params_file"), {"use_sim_time": LaunchConfiguration("use_sim_time")}],
                  remappings=[("image", LaunchConfiguration("image")), ("camera_info", LaunchConfiguration("camera_info")),
                              ("odom", LaunchConfiguration("odom"))])
    plain = Node(executable="gvdepth_node", condition=UnlessCondition(use_lifecycle), **common)
    managed = LifecycleNode(executable="gvdepth_lifecycle_node", condition=IfCondition(use_lifecycle), **common)
    autostart = PythonExpression(["'", use_lifecycle, "'.lower() == 'true' and '", LaunchConfiguration("autostart"),
                                  "'.lower() == 'true'"])
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(managed),
                                            transition_id=Transition.TRANSITION_CONFIGURE),
                          condition=IfCondition(autostart))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=managed, goal_state="inactive",
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(managed),
                                              transition_id=Transition.TRANSITION_ACTIVATE))]),
        condition=IfCondition(autostart))
    return LaunchDescription(arguments + [
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", LaunchConfiguration("fastdds_profile")),
        plain, managed, activate, configure])
