"""launch/gvdepth.launch.py, read as source (``launch`` is not on PyPI): its arguments, executables, node name,
remappings and parameter names against the node's settings and setup.py."""
import ast
import re
from pathlib import Path

from gvdepth_ros.settings import NODE_NAME, SPECS

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "launch" / "gvdepth.launch.py"
#: the topics the node subscribes to (gvdepth_ros/node.py), which a launch file may remap
INPUT_TOPICS = {"image", "camera_info", "odom"}


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def _strings(node):
    return [n.value for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def test_the_launch_file_declares_what_a_user_sets_and_uses_only_what_it_declares():
    tree = ast.parse(LAUNCH.read_text())
    declared = {call.args[0].value for call in _calls(tree, "DeclareLaunchArgument")}
    assert {"params_file", "image", "camera_info", "use_lifecycle", "autostart", "namespace"} <= declared
    used = {call.args[0].value for call in _calls(tree, "LaunchConfiguration")}
    assert used <= declared, f"used but not declared: {used - declared}"
    assert declared - used == set(), f"declared but unused: {declared - used}"
    defaults = {call.args[0].value: next(k.value for k in call.keywords if k.arg == "default_value")
                for call in _calls(tree, "DeclareLaunchArgument")}
    default_params = [s for s in _strings(defaults["params_file"]) if s.endswith(".yaml")]
    assert default_params and all((REPO / "params" / name).is_file() for name in default_params)


def test_its_nodes_are_the_installed_executables_with_the_nodes_name_topics_and_parameters():
    tree = ast.parse(LAUNCH.read_text())
    [common] = [n.value for n in ast.walk(tree) if isinstance(n, ast.Assign) and n.targets[0].id == "common"]
    keywords = {k.arg: k.value for k in common.keywords}
    assert keywords["package"].value == "gvdepth"
    name = keywords["name"]  # the params files' section name: a literal or the file's NODE_NAME constant
    if isinstance(name, ast.Name):
        [value] = [n.value.value for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == name.id]
    else:
        value = name.value
    assert value == NODE_NAME
    remapped = {t.elts[0].value for t in keywords["remappings"].elts}
    assert remapped <= INPUT_TOPICS and {"image", "camera_info"} <= remapped
    node_source = (REPO / "gvdepth_ros" / "node.py").read_text()
    for topic in remapped:
        assert re.search(rf'create_subscription\(\w+, "{topic}"', node_source), topic
    parameters = {key.value for d in ast.walk(keywords["parameters"]) if isinstance(d, ast.Dict) for key in d.keys}
    assert parameters <= set(SPECS) | {"use_sim_time"}  # use_sim_time: every rclpy node's own
    executables = {k.value.value for call in _calls(tree, "Node") + _calls(tree, "LifecycleNode")
                   for k in call.keywords if k.arg == "executable"}
    assert executables == {"gvdepth_node", "gvdepth_lifecycle_node"}
    setup = (REPO / "setup.py").read_text()
    for executable in executables:
        assert re.search(rf'"{executable} = gvdepth_ros\.node:\w+"', setup), executable
    assert 'glob("launch/*.launch.py")' in setup  # installed to share/gvdepth/launch


def test_every_shipped_params_file_is_for_the_launched_node():
    from gvdepth_ros.settings import read_params_file

    for path in sorted((REPO / "params").glob("*.yaml")):
        assert f"{NODE_NAME}:" in path.read_text(), path.name
        read_params_file(path)  # every value valid
