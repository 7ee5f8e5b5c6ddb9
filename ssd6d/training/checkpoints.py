"""Where a run keeps its checkpoints, what ``resume=`` may point at, and what a resumed run may change.

A run directory holds ``checkpoints/last.pt``, ``checkpoints/previous.pt`` (the last.pt before it) and
``checkpoints/best.pt`` (the best validation score so far); all are ``ssd6d.model.checkpoint`` files, written atomically, and their ``extra`` holds ``best``,
``monitor``, ``monitor_mode`` and ``data`` (the run's data settings, see ``ssd6d.train.data_settings``;
files written before it existed lack it).

A resumed run must keep what the trained heads mean: the architecture (``model_config``), the meta (object
ids, view sphere, in-plane bins, image size, intrinsics), the objects' meshes and the data settings, and
it must have steps left to train (``check_resumable``). How it trains may change: optimiser, schedule,
``train.steps``, loss weights, augmentation (``ssd6d.training.resume``).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ssd6d.geometry.views import ViewConfig
from ssd6d.model.checkpoint import complete_model_config

CHECKPOINT_DIR = "checkpoints"
LAST, BEST = "last.pt", "best.pt"
PREVIOUS = "previous.pt"  # the last.pt before, for when the newest one's weights turn out to diverge
# meta keys a resumed run may change: the step counts on, and a dataset may move (another machine, a
# copy), so dataset_root is where the models were read, not which ones: their meshes are compared instead
RESUME_FREE_META_KEYS = frozenset({"step", "dataset_root"})
# what tells two objects' meshes apart in a checkpoint's object entries, cheaply
OBJECT_IDENTITY_KEYS = ("diameter", "source_faces")
ABSENT = "(absent)"
# The data group's _target_ as older checkpoints store it in extra["data"] -> its name now: the module
# training/synthetic_data.py became training/data_source.py (issue 28; the class kept its name). Resume checks
# compare the new name, so those checkpoints (the shipped lmo.pt among them) still resume.
RENAMED_DATA_TARGETS = {
    "ssd6d.training.synthetic_data.SyntheticTrainingData": "ssd6d.training.data_source.SyntheticTrainingData",
}


def resume_checkpoint_path(path: str | Path) -> Path:
    """The checkpoint to resume from: ``path`` itself when it is a file, else a run directory's last one."""
    path = Path(path)
    if path.is_file():
        return path
    if path.is_dir():
        last = path / CHECKPOINT_DIR / LAST
        if last.is_file():
            return last
        raise FileNotFoundError(f"resume={path}: the run directory has no {CHECKPOINT_DIR}/{LAST}")
    raise FileNotFoundError(f"resume={path}: no such checkpoint file or run directory")


def setting_changes(saved: Any, configured: Any, key: str = "") -> list[tuple[str, Any, Any]]:
    """``(dotted key, saved value, configured value)`` of every leaf of two nested dicts that differs; a key
    that only one side has is ``ABSENT`` on the other."""
    if isinstance(saved, dict) and isinstance(configured, dict):
        changes = []
        for name in sorted(saved.keys() | configured.keys(), key=str):
            changes += setting_changes(saved.get(name, ABSENT), configured.get(name, ABSENT),
                                       f"{key}.{name}" if key else str(name))
        return changes
    sequences = isinstance(saved, (list, tuple)) and isinstance(configured, (list, tuple))
    same = list(saved) == list(configured) if sequences else saved == configured  # a tuple is its list
    return [] if same else [(key, saved, configured)]


def object_identities(objects: list[dict] | None) -> dict | None:
    """``{obj_id: {diameter, source_faces}}`` of checkpoint object entries (None for none)."""
    if objects is None:
        return None
    return {int(entry["obj_id"]): {key: entry[key] for key in OBJECT_IDENTITY_KEYS} for entry in objects}


def renamed_data_target(data: dict) -> dict:
    """Stored data settings with an old ``_target_`` under its current name (``RENAMED_DATA_TARGETS``)."""
    target = data.get("_target_")
    return {**data, "_target_": RENAMED_DATA_TARGETS[target]} if target in RENAMED_DATA_TARGETS else data


def fixed_setting_changes(payload: dict, model_config: dict, meta: dict, data: dict | None,
                          objects: list[dict] | None) -> list[tuple[str, Any, Any]]:
    """What differs between checkpoint ``payload`` and a configured run in what a resume must keep. The data
    settings and the objects are compared only when both sides have them (older files lack them); model
    configs are completed (``complete_model_config``) first."""
    def fixed(settings: dict, free: Iterable[str]) -> dict:
        # "tiles": 1 and "box": "visible" where absent: files (and runs) from before data.tiles trained on
        # whole images, from before data.box on the boxes of the visible parts
        return {"tiles": 1, "box": "visible", **{key: value for key, value in settings.items() if key not in free}}

    fixed_meta, saved_meta = fixed(meta, RESUME_FREE_META_KEYS), fixed(payload["meta"], RESUME_FREE_META_KEYS)
    saved = {"model": complete_model_config(payload["model_config"]), "meta": saved_meta}
    configured = {"model": complete_model_config(model_config), "meta": fixed_meta}
    saved_data = (payload["extra"] or {}).get("data")
    if saved_data is not None and data is not None:
        # the view settings are compared in meta; files written before conf/views held them in data too
        saved["data"] = fixed(renamed_data_target(saved_data), (*ViewConfig.META_KEYS, "views"))
        configured["data"] = fixed(data, ("views",))
    saved_objects, configured_objects = object_identities(payload.get("objects")), object_identities(objects)
    if saved_objects is not None and configured_objects is not None:
        saved["objects"], configured["objects"] = saved_objects, configured_objects
    return setting_changes(saved, configured)


def check_resumable(payload: dict, path: str | Path, model_config: dict, meta: dict, data: dict | None,
                    objects: list[dict] | None, steps: int) -> None:
    """Raise ValueError unless a run configured with these settings can continue checkpoint ``payload``
    (read from ``path``) up to ``steps``: it names every fixed setting that differs, with both values."""
    changes = fixed_setting_changes(payload, model_config, meta, data, objects)
    if changes:
        listed = "; ".join(f"{key}: {old!r} in the checkpoint, {new!r} configured" for key, old, new in changes)
        raise ValueError(f"resume={path}: the checkpoint differs from the configured run in settings a resumed "
                         f"run must keep (they define what the trained heads mean): {listed}. Configure them as "
                         "the checkpoint has them, or start a new run")
    if payload["step"] >= steps:
        raise ValueError(f"resume={path}: the checkpoint is at step {payload['step']} and train.steps={steps}, "
                         f"so there is nothing left to train; set train.steps above {payload['step']}")
