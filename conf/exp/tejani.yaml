# @package _global_
# SSD-6D on Tejani et al.'s dataset, BOP's IC-MI: python -m ssd6d.train +exp=tejani data.root=/path/to/bop/icmi
# The paper's third setting: as +exp=linemod (InceptionV4 at 299, V = 337 views on the hemisphere, R = 19
# in-plane bins, Adam 3e-4) on IC-MI's six objects; after training, the best checkpoint is tested on its real
# test scenes (test/000001..000006) as +exp=lmo does. No data ships: the BOP folder icmi (bop.felk.cvut.cz,
# "IC-MI") holds models/ (models_info.json, obj_000001.ply .. obj_000006.ply, millimetres) and test/.
defaults:
  - linemod
  - /test: dataset              # then the best checkpoint on its real test split (conf/test/dataset.yaml)
  - override /dataset: icmi     # IC-MI's six objects, its camera and test split (conf/dataset/icmi.yaml)
  - override /infer: top20      # with +exp=lmo's decoding (conf/infer/top20.yaml)
