# python -m ssd6d.detect checkpoint=runs/<time>/checkpoints/best.pt input=path/to/image_or_folder
# python -m ssd6d.detect checkpoint=lmo input=path/to/photos   (the LM-O checkpoint shipped in the package)
# Writes <out_dir>/results.csv (BOP results, best pose per detection) and <out_dir>/overlays/<image>.png.
# python -m ssd6d.detect checkpoint=lmo input=clip.mp4   (or input=0, a camera): frame i is im_id i, the
# overlays go to <out_dir>/clip_poses.mp4; a progress bar, and the frames per second at the end.
# A checkpoint that stores the settings it was tested with (lmo does) decodes and refines with those; the
# infer / refine keys you type still win (refine=none, infer.score_threshold=0.3).
defaults:
  - infer: default       # thresholds, NMS, pool size (every setting: conf/infer/default.yaml)
  - refine: none         # none | rgb (contour refinement) | rgbd (projective ICP, needs depth); + verification
  - paths: default       # the cache folder (conf/paths/)
  - override hydra/output: ssd6d   # the run directory (conf/hydra/output/ssd6d.yaml)
  - _self_                 # (every setting: conf/refine/base.yaml, e.g. refine.rgb.n_rounds=4)

checkpoint: ???          # an ssd6d checkpoint (.pt) from python -m ssd6d.train, or the name of one shipped
                         # in the package (ssd6d/assets/checkpoints/<name>.pt, e.g. lmo)
input: ???               # one image (.png, .jpg), a folder of them, a video (.mp4, .avi, .mov, .mkv, .m4v,
                         # .webm) or a camera index (0: OpenCV's first camera; Ctrl-C ends it)
checkpoint_settings: true  # start from the checkpoint's stored decoding and refinement (when it has them),
                         # then apply the typed overrides; false = the infer and refine groups alone
out_dir: runs/detect/${now:%Y-%m-%d_%H-%M-%S}
intrinsics: null         # null = the checkpoint's training K scaled to each image (or video frame); or a
                         # BOP camera.json (fx, fy, cx, cy, width, height), whose size must match the images
dataset_root: null       # BOP dataset with the object meshes; null = the meshes stored in the checkpoint
                         # (older checkpoints without them: the checkpoint's dataset_root)
models_subdir: models
scene_id: null           # written to the results CSV; null = a BOP scene folder's (<split>/000002/rgb -> 2), else 0;
                         # im_id is the image's numeric name, else its index
device: cpu              # cpu, cuda, cuda:1, or auto (the GPU when there is one)
on_error: skip           # skip: report a failing image and go on (a count at the end); stop: end the run.
                         # Either way results.csv holds the images done
depth: null              # a folder of BOP depth PNGs named like the images (for refine=rgbd; a video's
                         # frame i: %06d.png)
depth_scale: 1.0         # depth PNG value * depth_scale = millimetres (BOP's scene_camera depth_scale)
threads: null            # torch's CPU threads; null = the cores this process may use that are not busy
                         # (a thread on a busy core holds every step up: 221 s a frame against 10.8 s)
overlays: true           # overlays/<image>.png, or for a video or camera <stem>_poses.mp4 (mp4v)
render_outlines: true    # the best poses' model outlines (needs headless OpenGL); false = boxes and axes only

hydra:
  run:
    dir: ${ssd6d_writable_dir:${out_dir}}  # out_dir, checked writable before Hydra opens its log file there
