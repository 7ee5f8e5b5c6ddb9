"""``python -m ssd6d.model.export <in.pt> <out.pt> [--fp16] [--dataset-root ROOT] [--max-faces N]``: a
checkpoint for shipping (``export_checkpoint``): no optimizer or scheduler state,
float16 weights with ``--fp16`` (read back as float32), meta and the object models kept, or added from
``--dataset-root`` (default: the checkpoint's training dataset) when the input has none. Prints the size."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import torch

from ssd6d.model.checkpoint import VERSION, checkpoint_sizes, read_checkpoint, write_payload
from ssd6d.model.objects import DEFAULT_MAX_FACES, decimated_entry, models_for_checkpoint, object_entries

MB = 1e6


def export_checkpoint(
    source: str | Path,
    target: str | Path,
    fp16: bool = False,
    dataset_root: str | Path | None = None,
    models_subdir: str = "models",
    max_faces: int | None = DEFAULT_MAX_FACES,
) -> Path:
    """Write a shipping copy of checkpoint ``source`` to ``target``: weights (floating ones cast to float16
    with ``fp16``), model_config, meta, step, extra and the objects; no optimizer or scheduler state. A source
    without objects gets them from ``dataset_root`` (default: its meta ``dataset_root``); stored meshes over
    ``max_faces`` faces are decimated. Raises ValueError when a weight does not fit float16."""
    source = Path(source)
    payload = read_checkpoint(source)
    objects = payload["objects"]
    if objects is None:
        models = models_for_checkpoint(payload, dataset_root, models_subdir, str(source))
        objects = object_entries(models, payload["meta"]["obj_ids"], max_faces=max_faces)
    elif max_faces is not None:
        objects = [decimated_entry(entry, max_faces) for entry in objects]
    state = payload["state_dict"]
    if fp16:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
        overflow = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if overflow:
            raise ValueError(f"{source}: weights {overflow[:5]} do not fit float16 (overflow); "
                             "export without fp16")
    return write_payload(target, {**payload, "version": VERSION, "state_dict": state, "objects": objects,
                           "optimizer": None, "scheduler": None})


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ssd6d.model.export",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("source", help="an ssd6d checkpoint (.pt)")
    parser.add_argument("target", help="where to write the exported checkpoint")
    parser.add_argument("--fp16", action="store_true", help="store floating weights as float16")
    parser.add_argument("--dataset-root", default=None,
                        help="BOP dataset with the object models, for a checkpoint that carries none")
    parser.add_argument("--models-subdir", default="models")
    parser.add_argument("--max-faces", type=int, default=DEFAULT_MAX_FACES,
                        help=f"decimate meshes above this many faces (default {DEFAULT_MAX_FACES}; "
                             "0 = keep every face)")
    args = parser.parse_args(argv)
    target = export_checkpoint(args.source, args.target, fp16=args.fp16, dataset_root=args.dataset_root,
                               models_subdir=args.models_subdir, max_faces=args.max_faces or None)
    payload = read_checkpoint(target)
    sizes = checkpoint_sizes(payload)
    faces = ", ".join(f"{e['name']} {len(e['faces'])}" for e in payload["objects"])
    print(f"{target}: {target.stat().st_size / MB:.2f} MB (weights {sizes['weights'] / MB:.2f} MB, "
          f"{len(payload['objects'])} objects {sizes['objects'] / MB:.2f} MB; faces: {faces})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
