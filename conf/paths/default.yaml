# Where the commands keep what they build once and reuse, each file named by a hash of what it was built from:
# the training's view banks (data.compose), the decoder's reference tables (infer), the refinement templates
# (refine). One key moves them all, e.g. paths.cache_dir=/scratch/ssd6d; null = no cache (build every time).
# ssd6d.io.CACHE_DIR is the Python API's default (a test keeps the two equal).
cache_dir: ~/.cache/ssd6d
