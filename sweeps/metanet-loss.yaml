# The paper's loss ablation (MSE / +cos / +scale / all three) on the goal fold's table:
# `make sweep GRID=sweeps/metanet-loss.yaml`, then `dvc exp show`.
target: report@goal
jobs: 1                 # each experiment trains a meta-network and evaluates the fold
grid:
  loss.cos: [false, true]
  loss.scale: [false, true]
