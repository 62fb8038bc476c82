"""ament_python-compatible setup: builds with colcon in a ROS workspace and with pip in a plain venv."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "gvdepth"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="GVDepth: zero-shot metric monocular depth for ground vehicles, with a ROS 2 node and bag tools",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["gvdepth_core", "gvdepth_core.*", "gvdepth_ros", "gvdepth_ros.*"]),
    package_data={"gvdepth_core": ["models/*.pt", "models/*.int8.json", "models/*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/params", sorted(glob("params/*.yaml") + glob("params/*.xml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    # Python dependencies are pinned in requirements.txt (torch must come from the local CPU build);
    # in a ROS install, package.xml names the system ones.
    install_requires=["setuptools"],
    # `--workers N` / `--ray-address` (the fleet tools); the same pin as requirements.txt
    extras_require={"fleet": ["ray==2.61.0"]},
    zip_safe=False,
    entry_points={"console_scripts": [
        "gvdepth = gvdepth_ros.cli:main",
        "gvdepth-node = gvdepth_ros.node:main",
        "gvdepth_node = gvdepth_ros.node:main",  # the name `ros2 run gvdepth gvdepth_node` looks for
        "gvdepth_lifecycle_node = gvdepth_ros.node:lifecycle_main",  # the managed node (launch: use_lifecycle)
    ]},
)
