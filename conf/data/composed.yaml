# Training batches composed on the training device from a per-view render bank (each view of each object
# rendered once on the optical axis, cached on disk) warped into place by the homography K R_ray R_z K^-1
# over background crops: no rendering in the training loop, no two batches alike. Validation stays full
# 3D renders (the online group's scenes). See ssd6d.data.compose and ssd6d.render.view_bank.
defaults:
  - online
  - _self_

batches: composed        # an experiment's data.compose settings apply only with this group (data=composed)

compose:
  bank_view_level: null    # the bank's view sphere; null = view_level (a finer one shows views in between)
  bank_distances: null     # metres; null = one, the geometric mean of scene.distance_range (the rest is a scale)
  crop_size: 128           # pixels of each bank render (the object's bounding sphere fills it)
  num_lights: 4            # random lightings rendered per view
  max_lights: 1            # directional lights in each lighting: 1..max_lights (up to 4), random colours
  material_jitter: false   # a random glossiness (metallic, roughness) per lighting
  cache_dir: ${paths.cache_dir}  # banks are cached by a hash of the meshes and these settings (conf/paths/)
  workers: 2               # spawn-started processes rendering the bank (0 = in this process)
  instance_gain_jitter: 0.3  # each object's colours times a gain in [0.7, 1.3] (light varies per object)
  background_color_jitter: 0.3  # each background's gain and contrast in [0.7, 1.3], a tint of a third of that
  procedural_background_p: 0.3  # share of backgrounds (and distractor fills) that are procedural textures
  max_distractors: 3       # unlabelled textured shapes per image (0..3) at random depths: they occlude
  distractor_size: [0.1, 0.4]  # a distractor's diameter, fraction of the image side
  cutout_dir: null         # a folder of PNG cut-outs (pictures with a transparent surround: `apt-get install
                           # tuxpaint-stamps-default` gives /usr/share/tuxpaint/stamps); null = none
  cutout_p: 0.0            # share of the distractors that are such cut-outs (ssd6d.data.cutouts) instead of shapes
  max_cutouts: 512         # pictures held on the device (a random choice of a larger folder)
  max_backgrounds: 256     # photos held on the device (a random choice of a larger folder)
  prefetch: true           # compose the next batch in a background thread during the training step
