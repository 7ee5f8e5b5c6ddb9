"""Files shipped inside the package.

``LMO_DEMO_ROOT``: a minimal BOP dataset root (``models/`` only, plus ``camera.json``) with three small LM-O
models — ape (1), duck (9) and glue (11, symmetric) — for the embedded demo and tests. CC BY-SA 4.0; see
``lmo_demo/ATTRIBUTION.md``. Configs name it ``${ssd6d_demo_root:}`` (resolver registered on import).
"""

from pathlib import Path

from omegaconf import OmegaConf

LMO_DEMO_ROOT = Path(__file__).resolve().parent / "lmo_demo"
# three real LM-O test frames (scene 2, images 3, 8, 17) as a BOP root with models_eval/: CC BY-SA 4.0, see
# lmo_frames/ATTRIBUTION.md; make demo runs the shipped checkpoint (checkpoints/lmo.pt) on them
LMO_FRAMES_ROOT = Path(__file__).resolve().parent / "lmo_frames"

OmegaConf.register_new_resolver("ssd6d_demo_root", lambda: str(LMO_DEMO_ROOT), replace=True)
