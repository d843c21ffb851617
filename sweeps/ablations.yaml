# The paper's ablations (§5, App. tables) as queued DVC experiments on one fold:
# `make ablations FOLD=goal` (or `wizard ablations --fold goal`); tables in
# artifacts/report/ablations/<fold>/. Each ablation is its own grid; every other value stays
# params.yaml's. `{fold}` in the target is the fold given.
target: evaluate@{fold}
jobs: 1                 # each experiment trains a meta-network, generates and evaluates the fold
fixed:                  # set in every experiment: no ablation changes the base or the experts, so
  evaluate.methods: [wizard]  # the table reads theirs from the workspace's evaluation of the fold
ablations:
  loss:                 # MSE / +cos / +scale / all three
    loss.cos: [false, true]
    loss.scale: [false, true]
  support:              # |S|: evidence demos averaged into each embedding
    evidence.support: [1, 2, 4]
  modality:             # the evidence the embedding reads
    evidence.slice: [language, vision, both]
  averaging:            # task-level against dataset-level averaging of the evidence
    evidence.averaging: [task, dataset]
