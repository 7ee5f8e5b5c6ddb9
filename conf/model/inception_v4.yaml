# SSD-6D's network: InceptionV4 at 299 x 299, six maps 71, 35, 17, 9, 5, 3.
defaults:
  - default
  - _self_

backbone: inception_v4
image_size: 299
