# Rendered from profiles/ by `wizard profile default` — edit profiles/*.yaml, not this file.
# profile: default
# sha256: 29268db40240bd317392de45be520959bbbffc91a31c61869a316300d03e33e7
backbone:
  kind: tiny
  checkpoint: null
  image_size: 64
  chunk_size: 10
  n_action_steps: 5
  tokenizer_max_length: 48
  num_inference_steps: 10
  dtype: float32
  seed: 0
  tiny:
    vlm_width: 128
    vlm_mlp_dim: 256
    expert_width: 64
    expert_mlp_dim: 128
    depth: 3
    head_dim: 16
    num_kv_heads: 1
    vision_width: 64
    vision_depth: 2
    vision_heads: 4
    vision_mlp_dim: 128
    patch_size: 16
lora:
  rank: 16
  alpha: 16.0
  dropout: 0.0
  targets: all-linear
  init: gaussian
sim:
  cameras:
  - agentview
  - robot0_eye_in_hand
  gl: egl
  msaa: false
  reflections: false
  render_mesh_faces: 2000
  control_freq: 20
  settle_steps: 10
  hard_reset: false
demos:
  source: scripted
  root: null
  tasks: null
  tasks_by_suite:
    libero_90:
    - 0
    - 7
    - 9
    - 17
    - 19
    - 20
    - 26
    - 43
    - 51
    - 55
    - 67
    - 79
  episodes_per_task: 5
  episodes_by_suite:
    libero_90: 3
  meta_tasks: []
  max_attempts_factor: 2
  give_up_after: 3
  fps: 20
  image_size: 64
  init_noise: 0.01
  action_noise: 0.0
  max_steps: 600
  seed: 0
  workers: 2
  heldout: 1
  evidence: 1
  min_official_distance: 0.001
pretrain:
  image_shift: 4
  max_episodes_per_task: null
  compile: true
  epochs: null
  min_steps: 0
  train:
    steps: 9600
    batch_size: 16
    grad_accum: 1
    lr: 0.001
    min_lr: 0.0001
    warmup_steps: 50
    weight_decay: 0.01
    beta1: 0.9
    beta2: 0.999
    grad_clip: 1.0
    optimizer: adamw
    precision: 'no'
    checkpoint_every: 3200
    log_every: 20
    seed: 0
    num_threads: 0
experts:
  image_shift: 4
  max_episodes_per_task: null
  epochs: 12.0
  min_steps: 600
  train:
    steps: 2400
    batch_size: 8
    grad_accum: 1
    lr: 0.002
    min_lr: 0.0002
    warmup_steps: 25
    weight_decay: 0.0
    beta1: 0.9
    beta2: 0.999
    grad_clip: 1.0
    optimizer: adamw
    precision: 'no'
    checkpoint_every: 0
    log_every: 10
    seed: 0
    num_threads: 1
  compile: true
experts_stage:
  workers: 2
  tasks: null
  scene_init: false
  scene_init_steps: 3000
snapshots:
  every: 10
  train:
    steps: 50
    batch_size: 8
    grad_accum: 1
    lr: 1.0e-05
    min_lr: 1.0e-07
    warmup_steps: 0
    weight_decay: 0.0
    beta1: 0.9
    beta2: 0.999
    grad_clip: 1.0
    optimizer: adamw
    precision: 'no'
    checkpoint_every: 0
    log_every: 5
    seed: 0
    num_threads: 1
metanet:
  embed_dim: 0
  tokens: 0
  height: 0
  width: 0
  channels:
  - 32
  - 32
  - 32
  - 128
  block_heights:
  - 32
  - 32
  - 16
  - 16
  kernel: 7
  dropout: 0.15
  scale_hidden: 256
  target: chunk
  predict: ab
  rescale: affine
  pool: interp
  decoder: conv
  code_dim: 64
  shrink: none
  shrink_grid:
  - 0.0
  - 0.5
  - 1.0
  - 1.5
  shrink_tasks: 3
  anchor: mean
  bandwidth: 1.0
embed:
  frames: 3
  cameras:
  - image
  frame_choice: uniform
  batch_size: 8
  seed: 0
metadataset:
  rows_per_shard: 64
  folds: null
evidence:
  slice: both
  averaging: task
  support: 1
  noise: 0.05
loss:
  mse: true
  scale: true
  cos: true
  lambda_scale: 1.0
  lambda_cos: 1.0
  criterion_weight: true
  functional: 0.0
  functional_batch: 8
  functional_tasks: 2
train_meta:
  steps: 600
  batch_size: 6
  grad_accum: 1
  lr: 0.001
  min_lr: 1.0e-05
  warmup_steps: 50
  weight_decay: 0.1
  beta1: 0.9
  beta2: 0.999
  grad_clip: 1.0
  optimizer: adamw
  precision: 'no'
  checkpoint_every: 0
  log_every: 10
  seed: 0
  num_threads: 0
mt_vla:
  image_shift: 4
  max_episodes_per_task: null
  compile: true
  epochs: null
  min_steps: 0
  train:
    steps: 600
    batch_size: 8
    grad_accum: 1
    lr: 0.001
    min_lr: 0.0001
    warmup_steps: 25
    weight_decay: 0.0
    beta1: 0.9
    beta2: 0.999
    grad_clip: 1.0
    optimizer: adamw
    precision: 'no'
    checkpoint_every: 0
    log_every: 10
    seed: 0
    num_threads: 0
evaluate:
  init_states: 2
  replan_every: 5
  methods: null
  workers: 2
  seed: 0
  videos_per_method: 1
  image_size: 64
  ladder_train_tasks: 6
  max_steps: null
  sample: zero
  max_error_fraction: 0.1
closed_loop:
  suite: libero_goal
  tasks:
  - 1
  - 7
  - 9
  episodes_per_task: 50
  heldout: 2
  action_noise: 0.1
  expert_steps: 9000
  init_states: 10
  max_steps: null
  sample: zero
  scales:
  - 0.7
  - 0.5
  - 0.2
  mean_of_others: true
warmstart:
  steps: null
  every: 25
  workers: 2
data_efficiency:
  fractions:
  - 0.25
  - 0.5
  - 0.75
  - 1.0
  seeds:
  - 0
  - 1
  init_states: 2
workers:
  backend: local
  address: ''
  max_retries: 2
  resources:
    cpus: 1
    gpus: 0
    memory_gb: 0
  stages: {}
