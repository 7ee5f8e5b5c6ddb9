# @package _global_
# The three LM-O models shipped in the package (ssd6d/assets/lmo_demo: models/ and LM-O's camera.json), for
# python -m ssd6d.train +exp=demo and make demo: no folder to give, no real test split.
dataset:
  name: demo
  names: {1: ape, 9: duck, 11: glue}   # glue is symmetric
  test_split: null        # its test scenes are synthetic (the demo: section of +exp=demo)

data:
  root: ${ssd6d_demo_root:}
  obj_ids: ${oc.dict.keys:dataset.names}   # the three named above
  camera: null            # <root>/camera.json: LM-O's Kinect
