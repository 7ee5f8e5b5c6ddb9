# From network outputs to detections with 6D pose pools (ssd6d.infer.DecoderConfig; a test keeps these equal
# to its defaults). Detect, train's test stage, the demo and the ablation take it from here:
#   python -m ssd6d.detect checkpoint=lmo input=photos/ infer.score_threshold=0.3 infer.top_k=20
score_threshold: 0.5     # one value or one per class (in the checkpoint's obj_ids order)
nms_iou: 0.45            # per-class NMS
top_k: 100               # detections kept per image
pre_nms_top_k: 1000      # boxes NMS sees per image
max_per_class: null      # most detections kept per image and class (null: no cap)
top_views: 12            # each detection's pool: top views x top in-plane bins (the paper's: 3 x 3); refinement
                         # and verification pick among them, so a larger pool pays when refining
top_inplanes: 3
off_axis: true           # networks are trained on ray-relative labels; false only for old
                         # checkpoints trained on on-axis labels
box_rounds: 1            # passes of a box pose head with a box correction, each on the box the one before
                         # corrected (1: one pass, on the SSD heads' boxes); the views are the first pass's
box_crops: 1             # crops of each box its head's outputs are averaged over (1: the box only)
box_fit_iterations: 3    # rounds of the box -> translation fit
z_ref: 0.5               # metres: the reference boxes' render distance (the paper's z_r)
cache_dir: ${paths.cache_dir}  # reference tables (conf/paths/; null = no cache)
