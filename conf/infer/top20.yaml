# The experiments' test decoding (+exp=demo, lmo, tejani): a lower score threshold and the 20 best detections
# an image, which the refinement then costs time for. An experiment picks it (defaults: - override /infer: top20);
# the checkpoint stores it.
defaults:
  - default
  - _self_

score_threshold: 0.3
top_k: 20
