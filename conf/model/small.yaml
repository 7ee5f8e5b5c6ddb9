# A small timm backbone (MobileNetV3-Small, ~1 M parameters) with six maps: trains on a CPU.
defaults:
  - default
  - _self_

backbone: mobilenetv3_small_100    # or resnet18
image_size: 160
