# @package _global_
# Occluded LineMOD (BOP "lmo", bop.felk.cvut.cz/datasets): an experiment picks it (defaults: - /dataset: lmo)
# and the command line gives the folder, data.root=/path/to/bop/lmo (models/, camera.json, test/).
dataset:
  name: lmo
  names: {1: ape, 5: can, 6: cat, 8: driller, 9: duck, 10: eggbox, 11: glue, 12: holepuncher}
  test_split: test        # the real frames (test/000002) an experiment's test: block evaluates

data:
  root: ???
  obj_ids: ${oc.dict.keys:dataset.names}   # its eight annotated objects, named above
  camera: null            # <root>/camera.json: the Kinect's 640 x 480 (fx 572.4114, fy 573.57043)
