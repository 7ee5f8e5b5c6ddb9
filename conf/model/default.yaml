# What every network config shares (model/small, lite0, inception_v4 start from it; give `backbone` and
# `image_size`). Keys are build_ssd6d's (ssd6d.model.ssd6d).
_target_: ssd6d.model.ssd6d.build_ssd6d
backbone: ???
image_size: ???
pretrained: false        # true = timm's ImageNet weights (download), or a path to a timm state dict
freeze_backbone: false   # true = fix the timm layers (weights and BatchNorm statistics) ...
trainable_stages: 0      # ... except the last k of its stages
aspect_ratios: null      # null = SSD300's per-map ratios
scales: null             # null = linear 0.1..0.9
head_channels: 0         # > 0: a 3x3 conv + BN + ReLU of this width before each map's predictor
box_pose: null           # null = views from the SSD heads (the paper); crop | roi: a head that sees each box (ssd6d.model.box_pose)
box_pose_crop: 96        # box_pose=crop: the crops' side in pixels
box_pose_per_class: false  # box_pose: views and in-plane angles per class, chosen by the box's class (else shared)
box_inplane_per_view: false  # box_pose: in-plane logits of each view (near the pole the in-plane label depends on the view)
box_refine: false        # box_pose: the head also corrects each box, and the translation comes from the corrected one
box_refine_frame: box    # box_refine: its deltas measured from the box (box) or from the crop's square (square,
                         # box_pose=crop only: a crop does not show the box's shorter side; ssd6d.model.box_pose)
box_refine_features: shared  # box_refine: its deltas from the view trunk's features (shared) or from a branch of its own
                         # (fine, box_pose=crop only: the two finest maps at 12 x 12 with the box drawn in; ssd6d.model.box_pose),
                         # or fine_aux: fine, and the view trunk trained on the deltas too (a training task only)
ssd_pose: true           # the SSD heads predict views and in-plane angles too (the paper's); false (box_pose
                         # only): classes and boxes, the pool's views from the box pose head alone, a cheaper
                         # training step (docs/benchmarks.md)
