#!/usr/bin/env bash
# The README's "fine-tune on your own robot" recipe, end to end on shared data, with its numbers written to
# docs/results/finetune_recipe.md. The shared KITTI raw drive stands in for a bag your robot recorded.
#
#   bash bench/finetune_recipe.sh [STEPS]        # default 300 steps (~8 min of the 2-core CPU)
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-300}
BIN=.venv/bin
OUT=out/recipe
DRIVE=../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_sfnd_sync
rm -rf "$OUT" && mkdir -p "$OUT"
start=$(date +%s)

# 1. "record" a bag with camera, CameraInfo, LiDAR and /tf_static (here: convert the shared drive)
$BIN/gvdepth convert "kitti-raw:$DRIVE" "$OUT/drive"
# 2. calibrate the camera's height and pitch from the LiDAR ground, on the part you will train on
$BIN/gvdepth calibrate "$OUT/drive" --frames 0:54 --json "$OUT/calibration.json" --write-params "$OUT/mine.yaml"
# 3. keep the later part for validation (never train on it)
$BIN/gvdepth convert "$OUT/drive" "$OUT/later" --frames 60:76
# 4. the bundled model on the later part, before fine-tuning
$BIN/gvdepth replay "$OUT/later" --params "$OUT/mine.yaml" --json "$OUT/before.json" > /dev/null
# 5. fine-tune the bundled model on the earlier part (its own recipe, your bag as the real data)
$BIN/gvdepth train --bag "$OUT/drive" --params "$OUT/mine.yaml" --frames 0:54 --steps "$STEPS" --out-dir "$OUT/train" \
    2> "$OUT/train.log"
# 6. replay the later part with the result
$BIN/gvdepth replay "$OUT/later" --params "$OUT/mine.yaml" --checkpoint "$OUT/train/last.pt" --json "$OUT/after.json" \
    --out "$OUT/after" > /dev/null
# 7. run the node with the result (it loads the checkpoint, reports ready, and stops on SIGINT)
export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/params/fastdds.xml ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=87
timeout -s INT 25 $BIN/gvdepth-node --ros-args --params-file "$OUT/mine.yaml" -p checkpoint:="$PWD/$OUT/train/last.pt" \
    > "$OUT/node.log" 2>&1 || true
grep -q "ready:" "$OUT/node.log" || { echo "the node did not start:"; cat "$OUT/node.log"; exit 1; }
end=$(date +%s)

$BIN/python - "$OUT" "$STEPS" "$((end - start))" <<'EOF'
import json, subprocess, sys
from pathlib import Path

out, steps, seconds = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
cal = json.loads((out / "calibration.json").read_text())
rows = []
for name in ("before", "after"):
    m = json.loads((out / f"{name}.json").read_text())
    cells = " | ".join(f"{m['metrics'][c]['abs_rel']:.3f} / {m['metrics'][c]['a1']:.3f}" for c in ("fused", "focal", "vertical"))
    rows.append(f"| {name} | {m['frames_scored']} | {cells} |")
node = next(line for line in (out / "node.log").read_text().splitlines() if "ready:" in line)
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
text = f"""# Fine-tuning on your own robot, measured

`bash bench/finetune_recipe.sh {steps}` at commit {commit}: {seconds / 60:.1f} min end to end on the 2-core CPU.
The shared KITTI raw drive (77 frames) stands in for a recorded bag. Calibration on frames 0-54:
h {cal['height_m']:.3f} m, pitch {cal['pitch_deg']:.2f}°. Fine-tuned for {steps} steps on frames 0-54;
scored on frames 60-76 (A.Rel / δ1 against the LiDAR, default height):

| model | frames | fused | focal | vertical |
|---|---|---|---|---|
{chr(10).join(rows)}

The bundled model already trained on this drive's frames 0-54, so this run shows the recipe working end to end
more than what fine-tuning buys on a new camera. The node then started with the result:
`{node.strip()[-160:]}`
"""
Path("docs/results/finetune_recipe.md").write_text(text)
print(text)
EOF
