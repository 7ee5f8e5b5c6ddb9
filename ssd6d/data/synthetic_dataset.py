"""Writing a synthetic BOP dataset: ``num_images`` scenes of a ``SceneGenerator`` (``ssd6d.data.synthetic_scenes``)
rendered in parallel worker processes into a BOP folder (models, RGB, depth, scene_gt, scene_gt_info,
scene_camera), resumably.

Image ``i`` is scene ``(seed, i)``, a pure function of both, so a run killed half-way and restarted writes only
the missing images; ``ssd6d_synth.json`` (the manifest) records everything the files depend on, and a folder
written with other arguments is refused, naming each difference. ``python -m ssd6d.synth`` is its command line.
Conventions as in ``ssd6d``: metres inside, BOP's millimetres in the files (``ssd6d.data.bop``).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ssd6d.data.bop import ObjectModel
from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator, SynthScene
from ssd6d.io import write_atomic

MANIFEST = "ssd6d_synth.json"
# How poses are sampled, recorded in the manifest: a folder written under another rule is not resumed.
POSE_SAMPLING = "ray_relative"


def _scene_and_image(index: int, images_per_scene: int) -> tuple[int, int]:
    return index // images_per_scene, index % images_per_scene


_worker_generator: SceneGenerator | None = None


def _init_worker(generator: SceneGenerator) -> None:
    global _worker_generator
    _worker_generator = generator  # unpickled without a renderer: each worker opens its own context


def _generate_in_worker(job: tuple[int, int]) -> tuple[int, SynthScene]:
    seed, index = job
    return index, _worker_generator.generate(seed, index)


def model_fingerprints(models: dict[int, ObjectModel]) -> dict[str, str]:
    """``{obj_id: sha1 of the mesh's vertices, faces and colours}``: another mesh under the same id changes it."""
    fingerprints = {}
    for obj_id, model in sorted(models.items()):
        digest = hashlib.sha1()
        for array in (model.mesh.vertices, model.mesh.faces, getattr(model.mesh.visual, "vertex_colors", None)):
            if array is not None:
                digest.update(np.ascontiguousarray(array).tobytes())
        fingerprints[str(obj_id)] = digest.hexdigest()
    return fingerprints


def _manifest_differences(existing: dict, manifest: dict, defaults: dict, prefix: str = "") -> list[str]:
    """``"key: old there, new now"`` for every differing key, nested dicts by their dotted keys. A key that
    ``existing`` lacks but ``defaults`` holds is a setting added since that manifest was written: it was made
    with the setting's default."""
    out = []
    for key in sorted(set(existing) | set(manifest)):
        old, new = existing.get(key, defaults.get(key, "not recorded")), manifest.get(key, "not given")
        if isinstance(old, dict) and isinstance(new, dict):
            out += _manifest_differences(old, new, defaults.get(key) or {}, f"{prefix}{key}.")
        elif old != new:
            out.append(f"{prefix}{key}: {old} there, {new} now")
    return out


def _check_manifest(root: Path, manifest: dict) -> None:
    path = root / MANIFEST
    if path.is_file():
        defaults = json.loads(json.dumps({"scene_config": asdict(SceneConfig())}))
        differences = _manifest_differences(json.loads(path.read_text()), manifest, defaults)
        if differences:
            raise ValueError(
                f"{root} holds a synthetic dataset made with other arguments ({'; '.join(differences)}); resume "
                "with the same arguments or write to a new folder"
            )
    else:
        write_atomic(path, json.dumps(manifest, indent=1).encode())


def write_synthetic_dataset(
    root: str | Path,
    generator: SceneGenerator,
    num_images: int,
    seed: int = 0,
    workers: int = 0,
    split: str = "train",
    images_per_scene: int = 1000,
    flush_every: int = 25,
    with_depth: bool = True,
    progress: bool = True,
) -> Path:
    """Write ``num_images`` scenes of ``generator`` as a BOP dataset under ``root`` (models included).

    Image ``i`` is scene ``(seed, i)`` and lands in scene ``i // images_per_scene``; a run killed half-way
    and restarted with the same arguments writes only the missing images (each file is written
    atomically and ``scene_gt.json`` lists only completed frames). ``workers > 0`` renders in that many
    spawn-started processes, each with its own GL context. Returns ``root``.
    """
    from tqdm import tqdm

    from ssd6d.data.bop import SceneWriter, write_models

    if num_images < 1 or images_per_scene < 1 or workers < 0:
        raise ValueError(f"need num_images >= 1, images_per_scene >= 1 and workers >= 0, got {num_images}, "
                         f"{images_per_scene}, {workers}")
    root = Path(root)
    manifest = {  # everything the written files depend on (not workers, flush_every, progress)
        "seed": seed,
        "num_images": num_images,
        "images_per_scene": images_per_scene,
        "split": split,
        "with_depth": with_depth,
        "obj_ids": generator.obj_ids,
        "models": model_fingerprints(generator.models),
        "backgrounds": generator.backgrounds.description(),
        "scene_config": asdict(generator.config),
        "pose_sampling": POSE_SAMPLING,
        "K": generator.K.tolist(),
    }
    _check_manifest(root, json.loads(json.dumps(manifest)))
    for stale in root.rglob(".*.tmp*"):  # a temporary file of a run killed mid-write (never a finished file)
        stale.unlink()
    if not (root / "models" / "models_info.json").is_file():
        write_models(root, generator.models)

    writers: dict[int, SceneWriter] = {}

    def writer_for(scene_id: int) -> SceneWriter:
        if scene_id not in writers:
            writers[scene_id] = SceneWriter(root, scene_id, split, flush_every=flush_every)
        return writers[scene_id]

    jobs = []
    for index in range(num_images):
        scene_id, im_id = _scene_and_image(index, images_per_scene)
        if im_id not in writer_for(scene_id):
            jobs.append((seed, index))
    bar = tqdm(total=num_images, initial=num_images - len(jobs), desc="synth", unit="img", disable=not progress)
    try:
        if workers > 0:
            context = multiprocessing.get_context("spawn")
            with context.Pool(workers, initializer=_init_worker, initargs=(generator,)) as pool:
                for index, scene in pool.imap(_generate_in_worker, jobs, chunksize=4):
                    _add_scene(writer_for, index, scene, images_per_scene, with_depth)
                    bar.update()
        else:
            for _, index in jobs:
                _add_scene(writer_for, index, generator.generate(seed, index), images_per_scene, with_depth)
                bar.update()
    finally:
        bar.close()
        for writer in writers.values():
            writer.close()
    return root


def _add_scene(writer_for, index: int, scene: SynthScene, images_per_scene: int, with_depth: bool) -> None:
    scene_id, im_id = _scene_and_image(index, images_per_scene)
    depth = scene.depth if with_depth else None
    writer_for(scene_id).add_frame(im_id, scene.rgb, scene.K, scene.instances, depth)
