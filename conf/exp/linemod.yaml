# @package _global_
# SSD-6D's LineMOD setting: python -m ssd6d.train +exp=linemod data.root=/path/to/bop/lm
# InceptionV4 at 299 (ImageNet weights, frozen), view sphere level 3 on the hemisphere (V = 337),
# in-plane -45..45 every 5 degrees (R = 19), Adam at 3e-4.
defaults:
  - /dataset: lm         # root, objects, camera (conf/dataset/lm.yaml)
  - override /model: inception_v4

data:
  num_images: 20000
  compose:               # training batches composed from the view bank (conf/data/composed.yaml)
    crop_size: 192       # objects reach ~200 px at 299: crops that need no upsampling (8 LM-O objects: 1.2 GB)

model:
  pretrained: true
  freeze_backbone: true

optim:
  optimizer:
    lr: 3.0e-4

train:
  batch_size: 16
  steps: 100000
