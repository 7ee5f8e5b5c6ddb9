# Every refinement and verification setting (ssd6d/refine/config.py documents each; a test keeps these equal
# to its defaults). Pick a mode with refine=none|rgb|rgbd; override any key, e.g. refine.rgb.n_rounds=4.
mode: rgb
verify: null             # rgb | rgbd | null (rgbd when there is depth)
keep_input: true         # score the input poses too; keep a refined pose only where it scores as well
rescore: false           # score each detection by network score x its chosen pose's verification score
depth_search: 0.0        # after rgb refinement, scale each pose's depth by 1 +- this (along its ray) to the
depth_step: 0.01         # best-verified factor, depth_step apart; 0 = off: the refinement finds depth (rgb.prior_sigma)
preselect: 0             # refine only the k best-verified hypotheses of each pool (0 = all): a wide pool, cheaply
preselect_depth_step: 0.05  # their verification at the best depth of 1 +- depth_search in these steps
edge_sigma: 1.0
max_depth_jump: 0.01
cache_dir: ${paths.cache_dir}  # contour/surface templates (conf/paths/; null = no cache)
templates:               # per-view contour and surface samples of each mesh, rendered once and cached
  view_level: 3          # full icosphere: 642 directions
  size: 192
  fill: 0.8
  contour_points: 200
  surface_points: 400
  max_depth_jump: 0.01
  seed: 0
  interior_points: 0     # edge points inside the outline (colour, creases), for scores.interior_weight
  interior_min_magnitude: 0.02
  interior_margin: 3
  interior_sigma: 1.0    # the interior edges' Gaussian scale on the template render, template pixels
  interior_albedo: false # edges of the object's colours only (ambient light), not of its shading
  fill_holes: 0.0        # the contour leaves out the rims of holes in the silhouette under this share of its area
rgb:                     # contour-to-edge alignment
  n_rounds: 8
  n_iters: 4
  search_radius: [20, 8]
  min_magnitude: 0.02
  min_abs_cos: 0.95
  robust_scale: [12.0, 3.0]
  min_correspondences: 20
  prior_sigma: [1.0, 1.0, 1.0, 0.05, 0.05, 0.3]  # rotation (rad), image shift (m at the depth), depth (m)
rgbd:                    # projective point-to-plane ICP
  n_rounds: 4
  n_iters: 10
  depth_gap: [0.05, 0.01]
  min_correspondences: 30
scores:                  # verification
  full_magnitude: 0.05
  max_depth_gap: 0.02
  interior_weight: 0.0   # each interior edge point's weight in the RGB score against a contour point's 1
  cos_power: 1.0         # the RGB score's |cos| to this power: edges only roughly along the outline count less
polish:                  # rgb: a last polish of each chosen pose on sharper edges (held-out synthetic LM-O: chosen
  depth_search: 0.0      # AR_MSSD 0.312 -> 0.362); its depth scaled by the best-verified factor in 1 +- this (0 = off) ...
  depth_step: 0.005
  edge_sigma: 0.5
  full_magnitude: 0.2
  n_rounds: 4            # ... then this many rounds of the rgb refinement, narrower (0 = none)
  search_radius: [6, 3]
  robust_scale: [3.0, 1.5]
occlusion:               # rgb: a second pass for detections that nearer ones hide (their hidden contour left out)
  active: false
  min_score: 0.3         # occluders: detections scored at least this (after rescoring) ...
  min_hidden: 0.1        # ... that hide at least this share of the chosen contour
  max_cover: 0.5         # an occluder covering more of the silhouette than this is taken for a duplicate
  depth_margin: 0.02     # nearer by more than this share of the depth
  closing: 1.0           # silhouettes: template points closed by this times their spacing
