# @package _global_
# Tejani et al.'s dataset (BOP "icmi", bop.felk.cvut.cz/datasets, "IC-MI"): an experiment picks it
# (defaults: - /dataset: icmi) and the command line gives the folder, data.root=/path/to/bop/icmi. No data ships.
dataset:
  name: icmi
  names: {1: camera, 2: coffee_cup, 3: joystick, 4: juice_carton, 5: milk, 6: shampoo}
  test_split: test        # its real test scenes test/000001..000006

data:
  root: '${ssd6d_required:"the folder of the BOP dataset IC-MI (Tejani et al.), data.root=/path/to/bop/icmi, with models/models_info.json, models/obj_000001.ply .. obj_000006.ply and test/<scene>/ (bop.felk.cvut.cz/datasets)"}'
  obj_ids: ${oc.dict.keys:dataset.names}   # the six named above
  camera: null            # <root>/camera.json
