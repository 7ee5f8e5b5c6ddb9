defaults:
  - base
  - _self_

mode: rgb
