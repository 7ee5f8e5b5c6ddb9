# python -m ssd6d.synth dataset_root=/path/to/bop/lmo out_dir=data/synth_lmo num_images=20000 workers=2
# Renders the dataset's CAD models at random poses over background photos into a BOP-format dataset.
# Poses are sampled as the picture shows them: the ray-relative pose R_rel (view, in-plane) in range at
# views.level, then the position t, and R = R_ray(t) @ R_rel (see ssd6d/data/synthetic_scenes.py).
defaults:
  - views: default
  - override hydra/output: ssd6d   # the run directory (conf/hydra/output/ssd6d.yaml)
  - _self_

dataset_root: ???        # a BOP dataset whose models/ are rendered
models_subdir: models
camera: null             # the dataset's camera, scaled to scene.width x height (ssd6d.data.camera): null =
                         # <dataset_root>/camera.json; a camera.json path (relative to it), or its fields
obj_ids: null            # null = every model of the dataset
out_dir: ???             # where the synthetic BOP dataset goes (resumable: rerun to continue)
num_images: 1000
seed: 0
workers: 2               # spawn-started render processes; 0 renders in this process
split: train
images_per_scene: 1000
with_depth: true
backgrounds: null        # a folder of photos (e.g. MS COCO train2017); null = scikit-image's photos

scene:
  _target_: ssd6d.data.synthetic_scenes.SceneConfig
  width: 640
  height: 480
  min_objects: 1
  max_objects: 4
  distance_range: [0.35, 1.5]
  views: ${views}        # ray-relative labels are guaranteed in the in-plane range of these (conf/views/)
  min_visib_fract: 0.3
  min_visib_pixels: 50
  border_margin: 0.05
  cluster_p: 0.0         # share of scenes whose objects gather around one point, so they hide each other, ...
  cluster_spread: 0.12   # ... each off it by a normal of this fraction of the image's side per axis
  max_distractors: 0     # 0..N textured clutter shapes per scene (unlabelled; they occlude and are occluded)
  distractor_size: [0.04, 0.15]   # their largest side, metres
  photometric: false     # the training's photometric augmentation (conf/augment/photometric's defaults)
  outline_noise: 0.0     # px: the image warped by a smooth random field of this std per axis, so that outlines are
  outline_noise_scale: 96.0  # not pixel-exact, as on real photos; drawn this many px apart (SceneConfig)
  cutout_dir: null       # a folder of cut-outs (RGBA PNGs, e.g. /usr/share/tuxpaint/stamps) pasted behind the objects ...
  max_cutouts: 0         # ... 0..N per scene, ...
  cutout_size: [30, 150] # ... this many pixels on their longer side, ...
  cutout_split: held_out # ... from this split of the folder (ssd6d.data.cutouts: every 10th picture is held out)

hydra:
  run:
    dir: runs/synth/${now:%Y-%m-%d_%H-%M-%S}  # out_dir is the dataset, not the run's log
