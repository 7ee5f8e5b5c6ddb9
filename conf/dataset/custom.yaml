# @package _global_
# Your own objects (python -m ssd6d.objects add mesh files --out my_objects/): +exp=custom picks it and the command
# line gives the folder and the camera, e.g.
#   python -m ssd6d.train +exp=custom objects=my_objects/ camera=camera.json data.background_dir=photos/
objects: '${ssd6d_required:"the folder python -m ssd6d.objects add wrote, objects=my_objects/ (its models/ with models_info.json and names.json)"}'
camera:                 # the camera the network will see: camera=camera.json (BOP's fx, fy, cx, cy, width, height),
  fx: null              # camera=photo.jpg (a photo it took: its Exif focal length, ssd6d.data.camera.camera_from_photo),
  fy: null              # or its fields in pixels: camera.fx=... camera.fy=... camera.cx=... camera.cy=...
  cx: null              # camera.width=... camera.height=...; a path is from where you type. All null: <objects>/camera.json
  cy: null
  width: null
  height: null

dataset:
  name: custom
  names: null           # <objects>/models/names.json names them (the mesh files' names; ssd6d.train.object_names)
  test_split: null      # no real test frames; dataset.test_split=test when <objects>/test/ holds BOP scenes

data:
  root: ${objects}
  obj_ids: null         # every object of the folder
  camera: ${ssd6d_camera:${camera}}
