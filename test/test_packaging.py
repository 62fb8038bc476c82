"""The package builds with colcon as an ament_python package, as in a ROS workspace."""
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_package_xml_is_format_3_ament_python_with_the_runtime_dependencies():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3" and root.findtext("name") == "gvdepth"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs", "std_msgs", "diagnostic_msgs", "lifecycle_msgs",
            "tf2_msgs", "launch", "launch_ros"} <= deps


def test_core_imports_nothing_from_ros():
    ros_import = re.compile(r"^\s*(import|from)\s+(rclpy|rosidl|sensor_msgs|nav_msgs|geometry_msgs|std_msgs|gvdepth_ros)\b",
                            re.MULTILINE)
    for path in (REPO / "gvdepth_core").rglob("*.py"):
        found = ros_import.search(path.read_text())
        assert found is None, f"{path.relative_to(REPO)} imports {found and found.group(2)}"


def _core_module_file(name: str) -> Path | None:
    path = REPO.joinpath(*name.split("."))
    return path / "__init__.py" if (path / "__init__.py").is_file() else path.with_suffix(".py") \
        if path.with_suffix(".py").is_file() else None


def core_imports(name: str) -> set[str]:
    """The gvdepth_core modules that module ``name`` imports anywhere in its text (inside functions too)."""
    import ast

    path = _core_module_file(name)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            parts = package.split(".")
            base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else [])) \
                if node.level else node.module or ""
            found |= {base} | {f"{base}.{alias.name}" for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return {m for m in found if m.startswith("gvdepth_core") and _core_module_file(m)}


def import_chain(start: str, forbidden: str) -> list[str] | None:
    """The chain of imports from ``start`` to a module under ``forbidden``, or None where there is none."""
    parent, stack = {start: None}, [start]
    while stack:
        module = stack.pop()
        if module.startswith(forbidden):
            chain = [module]
            while parent[chain[-1]] is not None:
                chain.append(parent[chain[-1]])
            return chain[::-1]
        for other in core_imports(module) - parent.keys():
            parent[other] = module
            stack.append(other)
    return None


INFERENCE_PATH = sorted(f"{room}.{p.stem}" for room in ("inference", "temporal")
                        for p in (REPO / "gvdepth_core" / room).glob("*.py") if p.stem != "__init__") + \
    ["geometry.camera", "geometry.transforms"]


@pytest.mark.parametrize("module", INFERENCE_PATH)
@pytest.mark.parametrize("forbidden", ["training", "evaluation"])
def test_the_inference_path_imports_nothing_from_training_or_evaluation(module, forbidden):
    chain = import_chain(f"gvdepth_core.{module}", f"gvdepth_core.{forbidden}")
    assert chain is None, " -> ".join(chain)


def test_the_node_imports_nothing_from_training_or_evaluation():
    """gvdepth_ros.node's own imports of the core, followed through the core."""
    import ast

    found = set()
    for node in ast.walk(ast.parse((REPO / "gvdepth_ros" / "node.py").read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("gvdepth_core"):
            found |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
    starts = sorted(m for m in found if _core_module_file(m))
    assert "gvdepth_core.inference.predictor" in starts
    for start in starts:
        for forbidden in ("gvdepth_core.training", "gvdepth_core.evaluation"):
            chain = import_chain(start, forbidden)
            assert chain is None, " -> ".join(chain)


def test_the_node_starts_without_torch_or_the_dataset_readers():
    """What the node imports at start-up, in a fresh process: not torch (its default backend is onnxruntime; torch
    alone costs seconds and a few hundred MB, and its import frees large blocks that raise glibc's mmap threshold,
    which :func:`~gvdepth_ros.node.tune_heap` is tested against) and not the dataset readers."""
    import subprocess
    import sys

    pytest.importorskip("rclpy", reason="rclpy (ros-jazzy-rclpy wheels) not installed")
    script = ("import sys, gvdepth_ros.node; "
              "print(' '.join(m for m in ('torch', 'gvdepth_core.data', 'gvdepth_core.training') if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.split()
    assert loaded == [], loaded


def test_the_core_has_at_most_ten_top_level_modules_and_no_import_circle():
    top = sorted(p.stem for p in (REPO / "gvdepth_core").glob("*.py"))
    assert len(top) <= 10, top
    modules = [".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
               for p in (REPO / "gvdepth_core").rglob("*.py")]
    for module in modules:
        for other in core_imports(module):
            assert module not in core_imports(other) or other == module, f"{module} <-> {other}"


def test_the_import_chain_check_finds_a_real_chain():
    assert import_chain("gvdepth_core.training.loop", "gvdepth_core.training.data") is not None
    assert import_chain("gvdepth_core.adapt", "gvdepth_core.training") is not None


@pytest.mark.slow
def test_colcon_build_installs_scripts_package_xml_and_params(tmp_path):
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")
    if colcon is None:
        pytest.skip("colcon is not installed (pip install colcon-core colcon-ros colcon-python-setup-py)")
    src = tmp_path / "src" / "gvdepth"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".venv", ".git", "out", "build", "install", "log",
                                                             "__pycache__", "*.egg-info"))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    result = subprocess.run([colcon, "build", "--base-paths", "src"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    install = tmp_path / "install" / "gvdepth"
    assert (install / "share" / "gvdepth" / "package.xml").is_file()
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "gvdepth").is_file()
    params = {p.name for p in (install / "share" / "gvdepth" / "params").iterdir()}
    assert "kitti.yaml" in params and "template.yaml" in params
    assert (install / "share" / "gvdepth" / "launch" / "gvdepth.launch.py").is_file()  # `ros2 launch gvdepth ...`
    for name in ("gvdepth", "gvdepth_node", "gvdepth-node", "gvdepth_lifecycle_node"):  # `ros2 run` looks in lib/gvdepth
        assert os.access(install / "lib" / "gvdepth" / name, os.X_OK), name
    script = install / "lib" / "gvdepth" / "gvdepth"
    site = next(install.glob("lib/python3*/site-packages"))
    if (REPO / "gvdepth_core" / "models" / "gvdepth_lite0_kitti.pt").is_file():  # the node's INT8 default needs both
        models = site / "gvdepth_core" / "models"
        assert (models / "gvdepth_lite0_kitti.pt").is_file() and (models / "gvdepth_lite0_kitti.int8.json").is_file()
    out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True,
                         env={**env, "PYTHONPATH": str(site)})
    assert out.returncode == 0 and "bench-model" in out.stdout, out.stderr


def test_ray_is_named_with_one_pin_in_requirements_setup_and_package_xml():
    pins = re.findall(r"^ray==([\d.]+)$", (REPO / "requirements.txt").read_text(), re.MULTILINE)
    assert len(pins) == 1
    assert f'"fleet": ["ray=={pins[0]}"]' in (REPO / "setup.py").read_text()
    root = ET.parse(REPO / "package.xml").getroot()
    ray = [e for e in root.findall("exec_depend") if e.text == "python3-ray-pip"]
    assert len(ray) == 1 and ray[0].get("condition") == "$GVDEPTH_FLEET == 1"
    assert f"ray=={pins[0]}" in (REPO / "package.xml").read_text()  # its comment names the same pin
