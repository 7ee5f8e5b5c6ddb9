defaults:
  - base
  - _self_

mode: none
