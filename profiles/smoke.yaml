# Profile `smoke` (CI): the same DAG at toy size, minutes. Deep-merged over profiles/default.yaml.
backbone:
  image_size: 32
  num_inference_steps: 4  # toy policy: fewer flow-matching steps per chunk (default 10)
  tiny: {patch_size: 8}   # 4x4 patches of a 32 px frame
lora: {rank: 4, alpha: 4.0}
demos:
  tasks: [1]
  tasks_by_suite: {libero_goal: [1, 2], libero_10: [0], libero_90: [9], libero_goal_syn: [9]}  # one synthetic task
  episodes_per_task: 3
  episodes_by_suite: {libero_90: 2}
  meta_tasks: [2]         # one meta-training-only task runs the libero_90 expert / snapshot / embed path
  max_attempts_factor: 2
  heldout: 1
  evidence: 1
  image_size: 32
  max_steps: 400
pretrain:                 # eager: a compile costs more than 30 toy steps (tests cover the compiled path)
  compile: false
  train: {steps: 30, batch_size: 8, warmup_steps: 3, checkpoint_every: 0, log_every: 5}
experts:                  # the per-frame budget at toy size: one pass, 2 to 10 steps
  compile: false
  epochs: 1.0
  min_steps: 2
  train: {steps: 10, batch_size: 4, warmup_steps: 2, log_every: 5}
snapshots:
  every: 5
  train: {steps: 10, batch_size: 4, log_every: 5}
embed: {frames: 2}
metadataset: {rows_per_shard: 16}
metanet:
  channels: [8, 8, 8, 16]
  block_heights: [8, 8, 4, 4]
  scale_hidden: 32
  shrink: inner           # the inner fold's path (a second meta-network, the adapters scored) at toy size
  shrink_grid: [0.0, 1.0]
  shrink_tasks: 1
train_meta: {steps: 20, batch_size: 4, warmup_steps: 2, checkpoint_every: 0, log_every: 5}
mt_vla:
  compile: false
  train: {steps: 10, batch_size: 4, warmup_steps: 2, log_every: 5}
evaluate:
  init_states: 1
  max_steps: 60           # toy policies never succeed: 60 steps (12 replans) exercise the closed loop
  ladder_train_tasks: 1
  image_size: 64
closed_loop: {tasks: [1], episodes_per_task: 3, heldout: 1, expert_steps: 3, init_states: 1, max_steps: 20, scales: [0.5], mean_of_others: false}
warmstart: {steps: 2, every: 1, workers: 1}
data_efficiency: {fractions: [0.5, 1.0], seeds: [0], init_states: 1}
