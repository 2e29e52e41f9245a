"""The whole mesh build for one source: fetch, convert, normalise, keypoints, outputs, contact sheet.

Outputs under ``out`` (``data/meshes``): ``obj/<source>/<name>.obj`` (+ ``.mtl``), the canonical mesh;
``models.jsonl`` rows (one per model, all sources built so far) with id, source, category, split, symmetry,
obj path, keypoint names and canonical points (K, 3) and the face count; and the contact sheet PNG.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2

from training.meshes.contact_sheet import contact_sheet
from training.meshes.convert import convert_single, scene_objects
from training.meshes.fetch import fetch
from training.meshes.labels import ModelRow
from training.meshes.normalise import normalise_mesh
from training.meshes.objfile import ObjMesh, write_obj
from training.meshes.real_instance import real_instance
from training.meshes.sources import Source
from training.synthetic.instance import Instance


def load_source_meshes(source: Source, raw: Path, rows: list[ModelRow]) -> dict[str, ObjMesh]:
    """model id -> file-frame ObjMesh for the rows of one source (scene files converted once each)."""
    scenes: dict[str, dict[str, ObjMesh]] = {}
    meshes = {}
    for row in rows:
        path = raw / row.path
        if not path.exists():
            raise FileNotFoundError(f"{row.id}: {path} is missing; is {row.path!r} among {source.name}'s members?")
        if source.scene:
            if row.path not in scenes:
                scenes[row.path] = scene_objects(path)
            if row.object not in scenes[row.path]:
                raise ValueError(f"{row.id}: no object {row.object!r} in {path}; has {sorted(scenes[row.path])}")
            meshes[row.id] = scenes[row.path][row.object]
        else:
            meshes[row.id] = convert_single(path, source.helpers)
    return meshes


def model_record(row: ModelRow, obj_path: Path, instance: Instance, faces: int) -> dict:
    """The models.jsonl entry of one built model."""
    return {"id": row.id, "source": row.source, "category": row.category, "split": row.split,
            "symmetry": row.symmetry.to_text(), "obj": str(obj_path), "faces": faces,
            "keypoint_names": list(instance.names),
            "keypoints": [[round(float(c), 6) for c in p] for p in instance.points]}


def build_source(source: Source, rows: list[ModelRow], out: Path, sheet: Path | None) -> list[dict]:
    """Build every row of ``source``; returns their models.jsonl entries (and writes the sheet when given)."""
    rows = [r for r in rows if r.source == source.name]
    if not rows:
        raise ValueError(f"models.csv has no rows for source {source.name}")
    raw = fetch(source, out)
    entries, sheet_entries = [], []
    for row_id, mesh in load_source_meshes(source, raw, rows).items():
        row = next(r for r in rows if r.id == row_id)
        canonical = normalise_mesh(mesh, row.up, row.front)
        obj_path = out / "obj" / f"{row.id.replace('/', '__')}.obj"
        write_obj(obj_path, canonical)
        instance = real_instance(row, canonical)
        entries.append(model_record(row, obj_path, instance, len(canonical.faces)))
        sheet_entries.append((row.id, row.split, instance))
    if sheet is not None:
        sheet.parent.mkdir(parents=True, exist_ok=True)
        # Level 9: the sheets are mostly flat grey, so it writes about half the bytes of OpenCV's default.
        cv2.imwrite(str(sheet), contact_sheet(sheet_entries), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return entries


def write_index(out: Path, entries: list[dict]) -> Path:
    """Merge ``entries`` into ``out/models.jsonl`` (replacing rows with the same id); returns its path."""
    path = out / "models.jsonl"
    existing = {}
    if path.exists():
        existing = {e["id"]: e for e in map(json.loads, path.read_text().splitlines()) if e}
    existing.update({e["id"]: e for e in entries})
    path.write_text("".join(json.dumps(e) + "\n" for e in sorted(existing.values(), key=lambda e: e["id"])))
    return path
