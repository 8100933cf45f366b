"""What the false boxes on sign-free full-HD frames are: class, score, size, with and without the
wide-frame pyramid (``ScaleConfig.max_width_px``).

Reads the GTSDB test frames 500-599 without an annotated sign in ../shared (read-only shared data; skips
with a message when it is missing), resizes them to 1920×1080 as ``build_finetuned.py`` does and runs the
shipped model (or ``--model``) as ``geosigns detect`` does, once with its pyramid and once with one pyramid
for every size (``max_width_px`` None). Output: sign_free_boxes.md / .json next to this file.

    python benchmarks/default_model/sign_free_boxes.py [--frames 20]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

from geosigns.config import DetectConfig
from geosigns.detect.detector import detect_image, model_scales
from geosigns.detect.model import default_model_path, load_model
from geosigns.provenance import git_revision
from geosigns.train import default_model as dm

HERE = Path(__file__).resolve().parent
SHARED = dm.SharedData(HERE.parents[1] / ".." / "shared")
FULL_HD = (1920, 1080)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--model", type=Path, default=None)
    args = parser.parse_args()
    if (skip := SHARED.skip_line()) is not None:
        print(skip)
        return 0
    torch.set_num_threads(2)
    shipped = load_model(args.model or default_model_path())
    frames = dm.sign_free_frames(SHARED, dm.TEST_FRAMES, FULL_HD)[: args.frames]
    runs = {
        "model's pyramid": shipped,
        "one pyramid for every size": shipped.with_net(scales=replace(shipped.scales, max_width_px=None)),
    }
    result: dict[str, object] = {
        "command": "python benchmarks/default_model/sign_free_boxes.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "frames": len(frames),
    }
    lines = [
        "# False boxes on sign-free full-HD frames (benchmarks/default_model/sign_free_boxes.py)",
        "",
        f"`{result['command']}` at {str(result['git_revision'])[:10]}: {len(frames)} GTSDB frames of 500-599 "
        "without an annotated sign, resized to 1920×1080; every box at the model's t_c is a false one.",
        "",
        "| pyramid | scales | boxes | per frame | by class | box heights [px] |",
        "|---|---|---|---|---|---|",
    ]
    for name, model in runs.items():
        boxes = []
        for image in frames:
            found = detect_image(model, image.rgb(), DetectConfig())
            for xyxy, score, code in zip(found.xyxy, found.scores, found.labels, strict=True):
                boxes.append(
                    {
                        "frame": image.name,
                        "class": str(code),
                        "score": round(float(score), 3),
                        "height_px": round(float(xyxy[3] - xyxy[1]), 1),
                    }
                )
        scales = model_scales(model, DetectConfig(), FULL_HD[0])
        by_class: dict[str, int] = {}
        for b in boxes:
            by_class[str(b["class"])] = by_class.get(str(b["class"]), 0) + 1
        result[name] = {"scales": [round(s, 4) for s in scales], "boxes": boxes}
        heights = sorted(float(b["height_px"]) for b in boxes)  # type: ignore[arg-type]
        lines.append(
            f"| {name} | {scales[0]:.3f} … {scales[-1]:.3f} | {len(boxes)} | "
            f"{len(boxes) / len(frames):.2f} | "
            + ", ".join(f"{c} {n}" for c, n in sorted(by_class.items()))
            + f" | {', '.join(f'{h:.0f}' for h in heights)} |"
        )
    (HERE / "sign_free_boxes.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    (HERE / "sign_free_boxes.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
