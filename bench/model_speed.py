#!/usr/bin/env python3
"""Model speed benchmark: the same as `gvdepth bench-model` (prints a table, writes JSON).

    python bench/model_speed.py --json out/bench_model.json [--backends eager,torchscript,compile,onnxruntime]
"""
import sys

from gvdepth_ros.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench-model", *sys.argv[1:]]))
