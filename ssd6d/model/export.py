"""``python -m ssd6d.model.export <in.pt> <out.pt> [--fp16] [--dataset-root ROOT] [--max-faces N]``: a
checkpoint for shipping (``ssd6d.model.checkpoint.export_checkpoint``): no optimizer or scheduler state,
float16 weights with ``--fp16`` (read back as float32), meta and the object models kept, or added from
``--dataset-root`` (default: the checkpoint's training dataset) when the input has none. Prints the size."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from ssd6d.model.checkpoint import DEFAULT_MAX_FACES, checkpoint_sizes, export_checkpoint, read_checkpoint

MB = 1e6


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
