# Synthetic scenes written once to a BOP folder (resumable: rerun to complete it), then read from there.
defaults:
  - online
  - _self_

batches: pregenerated    # chosen here (data=pregenerated), over an experiment's data.compose: those go unused

folder: ???              # where the synthetic BOP dataset goes / is
workers: 2               # spawn-started render processes for writing it
