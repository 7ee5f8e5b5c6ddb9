# SSD-6D's network: InceptionV4 at 299 x 299, six maps 71, 35, 17, 9, 5, 3.
_target_: ssd6d.model.ssd6d.build_ssd6d
backbone: inception_v4
image_size: 299
pretrained: false        # true = timm's ImageNet weights (download), or a path to a timm state dict
freeze_backbone: false
trainable_stages: 0      # with freeze_backbone: the last k timm stages still train
aspect_ratios: null
scales: null
head_channels: 0         # > 0: a 3x3 conv + BN + ReLU of this width before each map's predictor
box_pose: null           # null = views from the SSD heads (the paper); crop | roi: a head that sees each box (ssd6d.model.box_pose)
box_pose_crop: 96        # box_pose=crop: the crops' side in pixels
box_pose_per_class: false  # box_pose: views and in-plane angles per class, chosen by the box's class (else shared)
box_refine: false        # box_pose: the head also corrects each box, and the translation comes from the corrected one
