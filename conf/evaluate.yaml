# python -m ssd6d.evaluate dataset_root=/path/to/bop/lmo results=runs/detect/<time>/results.csv \
#     detections=runs/detect/<time>/detections.json
# Scores a BOP results CSV (ssd6d's or any method's) on a BOP dataset: per-object tables (Markdown, CSV),
# metrics.json and PNG plots in out_dir.
defaults:
  - override hydra/output: ssd6d   # the run directory (conf/hydra/output/ssd6d.yaml)
  - _self_

dataset_root: ???        # BOP dataset root (models/ or models_eval/, <split>/<scene>/...)
results: ???             # BOP results CSV: scene_id,im_id,obj_id,score,R,t,time
detections: null         # BOP 2D detection results JSON (ssd6d.detect's detections.json, one box per estimate):
                         # detection F1/AP from these network boxes; null = from the estimates' rendered poses
                         # (then pose IoU is n/a: it would be 100 % by construction); with it also COCO's
                         # AP@[.5:.95], AP50, AP75 (pycocotools, BOP's 2D detection task)
coco_boxes: amodal       # the COCO AP's ground-truth boxes from scene_gt_info.json: amodal = the whole object's
                         # (bbox_obj in the image; BOP's scene_gt_coco.json), modal = its visible part's (bbox_visib)
targets: toolkit         # valid GT of the BOP recalls: toolkit = the inst_count most visible instances of
                         # test_targets_bop19.json (the BOP leaderboard's rule); visib_fract = visib_fract >= 0.1
split: test
models_subdir: null      # null = models_eval/ when present (as BOP), else models/
out_dir: runs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
