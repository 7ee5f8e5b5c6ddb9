# python -m ssd6d.diagnose checkpoint=lmo dataset_root=/path/to/bop/lmo
# The stage report: per BOP'19 target, detection (against bbox_obj and bbox_visib) and the pose error of the
# network's top hypothesis, the pool's best, the chosen pose and the refined pool's best, per object and by
# visible fraction (ssd6d.eval.stages). Writes <out_dir>/stages.md, targets.csv, stage_recall.png, pools.pt.
# Decodes and refines as detect does: the checkpoint's stored settings, with what you type on top.
defaults:
  - infer: default
  - refine: none
  - paths: default
  - override hydra/output: ssd6d   # the run directory (conf/hydra/output/ssd6d.yaml)
  - _self_

checkpoint: ???          # an ssd6d checkpoint (.pt) or the name of a shipped one (lmo)
dataset_root: ???        # BOP dataset with ground truth (scene_gt.json, scene_gt_info.json) and its targets
split: test
checkpoint_settings: true  # start from the checkpoint's stored decoding and refinement, as detect does
models_subdir: null      # the errors' models: null = models_eval/ when present (as BOP), else models/
max_images: null         # only the first N target images (null = all)
device: cpu
out_dir: runs/diagnose/${now:%Y-%m-%d_%H-%M-%S}
