#!/usr/bin/env python3
"""Re-rendering real frames at other mounting heights (augment.raised_view, issue 29 item 3): how much of each
re-rendered view its surface depth explains, and what it looks like; writes docs/results/raised_views.{md,json,jpg}.

    python bench/raised_views.py                          # drive 0005 frames 0, 40, 80; -0.4, -0.2, +0.2, +0.4 m
    python bench/raised_views.py --frames 10,50 --changes -0.3,0.3

Per frame: the surface depth's cover (LiDAR, confident SGM, the gaps between scan lines), and per height change the
share of the new view seen (its colour and depth from the old view), sky, and masked (seen by the new mounting only,
or by neither sensor: filled in, no depth), the GT points kept, and the time of one re-rendering. The picture shows
each frame as it was and at the largest changes, masked pixels tinted magenta.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from provenance import head_commit
from real_accuracy import CITY, REPO

from gvdepth_core.training.augment import raised_view
from gvdepth_core.training.data import build_dataset, label_real_sky


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", default="0,40,80", help="drive 0005 frame indices (default: %(default)s)")
    parser.add_argument("--changes", default="-0.4,-0.2,0.2,0.4", help="height changes in metres (default: %(default)s)")
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "raised_views"))
    args = parser.parse_args(argv)
    if not CITY.exists():
        parser.error(f"{CITY} is missing (../shared/data)")
    frames = [int(f) for f in args.frames.split(",")]
    changes = [float(c) for c in args.changes.split(",")]
    rows, pictures = [], []
    for frame in frames:
        entry = {"format": "kitti-raw", "drive": str(CITY), "frames": [frame, frame], "ego_motion": "none",
                 "stereo": {"surfaces": True}}
        sample = label_real_sky(build_dataset(entry)[0])
        lidar_points = int(np.isfinite(sample.depth).sum())
        row = {"frame": frame, "surface": float(np.isfinite(sample.surface_depth).mean()),
               "sky": float(sample.sky.mean()), "changes": {}}
        strip = [sample.image]
        for change in changes:
            start = time.perf_counter()
            view = raised_view(sample, change)
            seconds = time.perf_counter() - start
            seen = np.isfinite(view.surface_depth)
            masked = ~seen & ~view.sky
            row["changes"][f"{change:+.2f}"] = {
                "seen": float(seen.mean()), "sky": float(view.sky.mean()), "masked": float(masked.mean()),
                "gt_kept": float(np.isfinite(view.depth).sum() / max(lidar_points, 1)), "seconds": seconds}
            if change in (min(changes), max(changes)):
                tinted = view.image.copy()
                tinted[masked] = (0.5 * tinted[masked] + 0.5 * np.array([255, 0, 255])).astype(np.uint8)
                strip.append(tinted)
        rows.append(row)
        pictures.append(np.concatenate(strip, 1))
    commit = head_commit()
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps({"commit": commit, "drive": str(CITY.name), "rows": rows}, indent=1))
    picture = np.concatenate(pictures, 0)
    picture = cv2.resize(picture, (picture.shape[1] // 3, picture.shape[0] // 3), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(out.with_suffix(".jpg")), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
    header = " | ".join(f"{c}: seen / sky / masked / GT kept" for c in row["changes"])
    lines = [f"# Re-rendered at other mounting heights (drive {CITY.name}, 1.65 m)", "",
             f"Made by `python bench/raised_views.py` at commit {commit}. `augment.raised_view` re-renders a frame from "
             "its surface depth (the LiDAR, confident SGM, the gaps between scan lines closed: `stereo.filled_between`) "
             "from the camera moved along the ground's normal; what the new mounting sees and the old did not, and "
             "what neither sensor measured, is masked (no depth, no sky label, colour filled in). Shares of the image.",
             "", f"| frame | surface | {header} | seconds |", "|---|---|" + "---|" * (len(changes) + 1)]
    for row in rows:
        cells = " | ".join(f"{c['seen']:.2f} / {c['sky']:.3f} / {c['masked']:.2f} / {c['gt_kept']:.2f}"
                           for c in row["changes"].values())
        seconds = np.median([c["seconds"] for c in row["changes"].values()])
        lines.append(f"| {row['frame']} | {row['surface']:.2f} | {cells} | {seconds:.2f} |")
    lines += ["", f"Each row of the picture: a frame as recorded, {min(changes):+.1f} m and {max(changes):+.1f} m "
              "(masked pixels tinted magenta).", "", f"![raised views]({out.with_suffix('.jpg').name})", ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
