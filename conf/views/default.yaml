# The (view, in-plane) classes (ssd6d.geometry.views.ViewConfig), the paper's: the upper hemisphere of a
# level-3 icosphere (337 views) and in-plane rotations -45..45 degrees every 5 (19 bins). Training data,
# labels, synthetic scenes and the checkpoint's meta all take them from here.
level: 3                 # icosphere subdivisions: 642 vertices, 337 on the upper hemisphere
hemisphere: true         # false: the full sphere
inplane_min_deg: -45.0
inplane_max_deg: 45.0
inplane_step_deg: 5.0
