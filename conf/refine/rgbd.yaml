defaults:
  - base
  - _self_

mode: rgbd
