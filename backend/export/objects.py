"""The fused object list on disk, in a run directory:

    objects.json   one entry per object: id, n_points, n_observations, center, extent (axis-aligned,
                   map frame), labels with counts, first/last frame, its crops (frame, stamp, box,
                   confidence, view direction, the detector's label, image and mask files) and the
                   frame segments it was fused from ([stamp_ns, index] pairs); plus the run's provenance
    objects.npz    points_<id> (N x 3 float64), colors_<id> (N x 3 float32), embeddings (K x D, row per object)
    crops/<id>_<k>.png   the kept crops, best first, with <id>_<k>_mask.png (the segment, 0/255)

Format 2 replaced format 1's ground-truth votes and instance crops (simulation only) by the
segments; the synthetic world's side channel keeps its own file (backend/simulated/truth.py).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from backend.mapping.objects import Crop, MapObject, SegmentRef
from shared.errors import InputError

OBJECTS_FORMAT_VERSION = 2


def save_objects(objects: Sequence[MapObject], out: Path, provenance: dict) -> Path:
    out = Path(out)
    crops_dir = out / "crops"
    crops_dir.mkdir(parents=True, exist_ok=True)
    entries = []
    arrays: dict[str, np.ndarray] = {}
    for obj in objects:
        crops = []
        for k, crop in enumerate(obj.crops):
            image_file = mask_file = None
            if crop.image is not None:
                image_file = f"crops/{obj.id}_{k}.png"
                cv2.imwrite(str(out / image_file), cv2.cvtColor(crop.image, cv2.COLOR_RGB2BGR))
            if crop.mask is not None:
                mask_file = f"crops/{obj.id}_{k}_mask.png"
                cv2.imwrite(str(out / mask_file), crop.mask.astype(np.uint8) * 255)
            crops.append({
                "frame_index": crop.frame_index, "stamp_ns": crop.stamp_ns, "box_xyxy": list(map(int, crop.box_xyxy)),
                "confidence": float(crop.confidence), "view_direction": np.asarray(crop.view_direction, float).tolist(),
                "image": image_file, "mask": mask_file, "label": crop.label,
            })
        entries.append({
            "id": obj.id, "n_points": int(len(obj.points)), "n_observations": int(obj.n_observations),
            "center": obj.center().tolist(), "extent": obj.extent().tolist(),
            "labels": dict(obj.labels), "first_frame": obj.first_frame, "last_frame": obj.last_frame,
            "crops": crops, "segments": [[int(s.stamp_ns), int(s.index)] for s in obj.segments],
        })
        arrays[f"points_{obj.id}"] = obj.points
        arrays[f"colors_{obj.id}"] = obj.colors.astype(np.float32)
    if objects:
        arrays["embeddings"] = np.stack([o.embedding for o in objects]).astype(np.float32)
        arrays["ids"] = np.array([o.id for o in objects], dtype=np.int64)
    np.savez_compressed(out / "objects.npz", **arrays)
    path = out / "objects.json"
    path.write_text(json.dumps({"format_version": OBJECTS_FORMAT_VERSION, "provenance": provenance, "objects": entries},
                               indent=1) + "\n", encoding="utf-8")
    return path


def load_objects(run_dir: Path) -> list[MapObject]:
    """The objects a run saved (crops keep their metadata; their pixels are loaded from the PNGs)."""
    from collections import Counter

    run_dir = Path(run_dir)
    data = json.loads((run_dir / "objects.json").read_text(encoding="utf-8"))
    if data.get("format_version") != OBJECTS_FORMAT_VERSION:
        raise InputError(f"{run_dir / 'objects.json'}: format_version {data.get('format_version')!r}, "
                         f"this build reads {OBJECTS_FORMAT_VERSION}")
    arrays = np.load(run_dir / "objects.npz")
    embeddings = {int(i): e for i, e in zip(arrays["ids"], arrays["embeddings"])} if "ids" in arrays else {}
    objects = []
    for entry in data["objects"]:
        crops = []
        for c in entry["crops"]:
            image = mask = None
            if c["image"]:
                bgr = cv2.imread(str(run_dir / c["image"]), cv2.IMREAD_COLOR)
                image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr is not None else None
            if c.get("mask"):
                mask = cv2.imread(str(run_dir / c["mask"]), cv2.IMREAD_GRAYSCALE) > 0
            crops.append(Crop(c["frame_index"], c["stamp_ns"], tuple(c["box_xyxy"]), c["confidence"],
                              np.array(c["view_direction"]), image, mask, c.get("label")))
        objects.append(MapObject(
            id=entry["id"], points=arrays[f"points_{entry['id']}"], colors=arrays[f"colors_{entry['id']}"],
            embedding=embeddings[entry["id"]], n_observations=entry["n_observations"], crops=crops,
            labels=Counter(entry["labels"]), first_frame=entry["first_frame"], last_frame=entry["last_frame"],
            segments=[SegmentRef(int(stamp), int(index)) for stamp, index in entry["segments"]],
        ))
    return objects
