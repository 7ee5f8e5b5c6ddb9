# Synthetic scenes of a BOP dataset's models, rendered on the fly in the DataLoader workers.
_target_: ssd6d.training.data_source.SyntheticTrainingData
root: ???                # a BOP dataset root whose models/ are rendered (e.g. LM-O)
obj_ids: null            # null = every model of the dataset
image_size: ${model.image_size}
num_images: 20000        # images per epoch (scene i of stream seed)
val_images: 64           # held-out scenes of another stream
seed: ${seed}
batches: online          # where the training batches come from, named by the group chosen (data=online,
                         # composed, pregenerated): an experiment's data.compose does not switch it
folder: null             # null = online; see data=pregenerated
workers: 0               # render processes for pre-generation
background_dir: null     # a folder of photos (MS COCO in the paper); null = scikit-image's photographs
width: 640               # render size: the dataset's camera scaled to it, then resized to image_size
height: 480
camera: null             # the dataset's camera (ssd6d.data.camera): null = <root>/camera.json; a camera.json path
                         # (relative to root), or its fields {fx: .., fy: .., cx: .., cy: .., width: .., height: ..}
tiles: 1                 # n > 1: render only the centre tile of that camera's n x n grid (ssd6d.infer.tiles):
                         # objects fill more of the network input; detection cuts test images into the same tiles
box: whole               # instance boxes of the whole object (BOP bbox_obj, clipped to the image), which the
                         # box -> translation step assumes; visible = of the visible part (bbox_visib)
views: ${views}          # the (view, in-plane) classes: the views group (conf/views/)
scene:                   # further ssd6d.data.synthetic_scenes.SceneConfig fields
  min_objects: 1
  max_objects: 4
  distance_range: [0.35, 1.5]
  min_visib_fract: 0.3
  min_visib_pixels: 50
  border_margin: 0.05
  cluster_p: 0.0         # share of scenes whose objects gather around one point, so they hide each other, ...
  cluster_spread: 0.12   # ... each off it by a normal of this fraction of the image's side per axis
