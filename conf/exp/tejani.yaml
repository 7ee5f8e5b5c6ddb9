# @package _global_
# SSD-6D on Tejani et al.'s dataset, BOP's IC-MI: python -m ssd6d.train +exp=tejani data.root=/path/to/bop/icmi
# The paper's third setting: as +exp=linemod (InceptionV4 at 299, V = 337 views on the hemisphere, R = 19
# in-plane bins, Adam 3e-4) on IC-MI's six objects; after training, the best checkpoint is tested on its real
# test scenes (test/000001..000006) as +exp=lmo does. No data ships: the BOP folder icmi (bop.felk.cvut.cz,
# "IC-MI") holds models/ (models_info.json, obj_000001.ply .. obj_000006.ply, millimetres) and test/.
defaults:
  - linemod

data:
  root: '${ssd6d_required:"the folder of the BOP dataset IC-MI (Tejani et al.), data.root=/path/to/bop/icmi, with models/models_info.json, models/obj_000001.ply .. obj_000006.ply and test/<scene>/ (bop.felk.cvut.cz/datasets)"}'
  obj_ids: [1, 2, 3, 4, 5, 6]   # camera, coffee cup, joystick, juice carton, milk, shampoo

test:
  root: ${data.root}
  split: test

infer:                   # the test stage's decoding (conf/infer/), stored in the checkpoint; as +exp=lmo
  score_threshold: 0.3
  top_k: 20
