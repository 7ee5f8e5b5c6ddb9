# @package _global_
# SSD-6D on Occluded LineMOD: python -m ssd6d.train +exp=lmo data.root=/path/to/bop/lmo
# The paper's settings (as +exp=linemod: InceptionV4 at 299, V = 337, R = 19, Adam 3e-4) on LM-O's eight
# objects; after training, its best checkpoint is tested on the real test images (<run>/test/: results.csv,
# overlays, eval/ tables and plots). Any checkpoint can be tested later with python -m ssd6d.detect and
# python -m ssd6d.evaluate.
defaults:
  - linemod
  - /test: dataset                       # then the best checkpoint on its real test split (conf/test/dataset.yaml)
  - override /dataset: lmo               # LM-O's eight objects, its camera and test split (conf/dataset/lmo.yaml)
  - override /infer: top20               # with this decoding, stored in the checkpoint (conf/infer/top20.yaml)

data:
  scene:
    max_objects: 6                       # LM-O scenes are cluttered: up to 8 objects occlude each other
    min_visib_fract: 0.1

