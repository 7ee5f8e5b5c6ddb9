# @package _global_
# Your own objects, trained on two CPU cores by the CPU recipe of the shipped LM-O checkpoint (conf/exp/lmo_cpu.yaml:
# ImageNet EfficientNet-Lite0, frozen, at 256 px on 320 x 240 tiles of the camera scaled to 640 x 480, composed
# cluttered scenes 0.6-1.5 m away; its decoding and RGB refinement stored in the checkpoint), on the objects of a
# folder python -m ssd6d.objects add wrote and the camera you give (conf/dataset/custom.yaml):
#   python -m ssd6d.objects add mug.ply drill.obj --out my_objects/
#   python -m ssd6d.train +exp=custom objects=my_objects/ camera=camera.json data.background_dir=photos/
# data.background_dir: any folder of photos (of where the objects will be seen, best); null = scikit-image's.
# The checkpoint (runs/<time>/checkpoints/best.pt) carries the meshes, their names and the camera:
#   python -m ssd6d.detect checkpoint=runs/<time>/checkpoints/best.pt input=photos_to_detect_in/
# The test stage runs only when the folder holds real test frames (dataset.test_split=test).
defaults:
  - lmo_cpu               # the recipe: everything but the dataset
  - override /dataset: custom
  - _self_
