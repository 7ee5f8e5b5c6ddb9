# @package _global_
# LineMOD (BOP "lm", bop.felk.cvut.cz/datasets): an experiment picks it (defaults: - /dataset: lm) and the
# command line gives the folder, data.root=/path/to/bop/lm (models/, camera.json, test/).
dataset:
  name: lm
  names: {1: ape, 2: benchvise, 3: bowl, 4: camera, 5: can, 6: cat, 7: cup, 8: driller, 9: duck, 10: eggbox,
          11: glue, 12: holepuncher, 13: iron, 14: lamp, 15: phone}
  test_split: test

data:
  root: ???
  obj_ids: null           # every model of the dataset
  camera: null            # <root>/camera.json: the Kinect's 640 x 480 (as LM-O's)
