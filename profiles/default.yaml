# WIZARD parameters, profile `default` (embedded, CPU: tiny pi0.5-shaped backbone, scripted
# demonstrations). params.yaml is rendered from this file by `wizard profile default`.

backbone:
  kind: tiny            # tiny | pretrained (a local lerobot pi0.5 checkpoint: set `checkpoint`)
  checkpoint: null
  image_size: 64        # policy input resolution (frames are resized-with-pad to this)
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
    patch_size: 16      # 4x4 patches per 64 px camera: 32 image tokens, ~2x cheaper steps than patch 8 (README)

lora:
  rank: 16
  alpha: 16.0
  dropout: 0.0
  targets: all-linear   # or a list of regexes over module names
  init: gaussian

sim:                    # rendering, shared by the demos and evaluate stages (one pixel convention;
                        # the frame size is demos.image_size / evaluate.image_size)
  cameras: [agentview, robot0_eye_in_hand]
  gl: egl
  msaa: false
  reflections: false    # ~30% cheaper frames on llvmpipe; the stove top loses its reflection (DESIGN §4)
  render_mesh_faces: 2000  # triangles per mesh in the render context only (64 px frames: 3.4x cheaper); 0: full
  control_freq: 20
  settle_steps: 10
  hard_reset: false

demos:
  source: scripted      # scripted | lerobot (an existing LeRobot LIBERO dataset at `root`)
  root: null
  tasks: null           # task indices (default: all)
  # libero_90 (pretraining corpus): 12 of the 43 tasks the scripted expert solves >= 80% of the
  # time (docs/scripted_expert.md), chosen for variety (close / open a drawer, into a drawer, stove
  # knob, moka pot, bowls, cabinet top, basket, tray, plate, caddy) within the one-hour budget;
  # the evaluation suites keep all tasks.
  tasks_by_suite:
    libero_90: [0, 7, 9, 17, 19, 20, 26, 43, 51, 55, 67, 79]
  episodes_per_task: 5  # evaluation suites: 3 train + 1 evidence + 1 held-out per task (4 -> 5:
                        # spatial experts 0.704x -> 0.647x of the base, side by side; README)
  episodes_by_suite: {libero_90: 3}  # all train (the pretraining suite is never evaluated)
  meta_tasks: []        # libero_90 tasks outside tasks_by_suite recorded like an evaluation task (episodes_per_task,
                        # heldout / evidence): their experts meta-train every fold's network, never scored
  max_attempts_factor: 2
  give_up_after: 3
  fps: 20
  image_size: 64
  init_noise: 0.01
  action_noise: 0.0     # DART: std of noise on the executed arm actions, labels stay the expert's (wizard_core/sim/scripted/motion.py)
  max_steps: 600
  seed: 0
  workers: 2
  heldout: 1
  evidence: 1
  min_official_distance: 0.001

pretrain:               # sized with the experts to the 0.5x target (README: ~85 min in all; 4,800 steps ~66 min, experts 0.57-0.6x)
  image_shift: 4
  max_episodes_per_task: null
  compile: true         # torch.compile of pi0.5's inner forward: 1.5-1.8x the steps per second (README, bench/bench_train.py)
  epochs: null          # a fixed step budget (train.steps)
  min_steps: 0
  train: {steps: 9600, batch_size: 16, grad_accum: 1, lr: 1.0e-3, min_lr: 1.0e-4, warmup_steps: 50, weight_decay: 0.01,
          beta1: 0.9, beta2: 0.999, grad_clip: 1.0, optimizer: adamw, precision: 'no', checkpoint_every: 3200,
          log_every: 20, seed: 0, num_threads: 0}

experts:                # App. E phase 1: AdamW (0.9, 0.999), clip 1, cosine, 25 warm-up steps to 5e-5 (CPU: lr 2e-3; budget with pretraining, README)
  image_shift: 4
  max_episodes_per_task: null
  # "until plateau" on a CPU budget: 12 passes over the task's training frames, at least 600 steps
  # (short tasks), at most train.steps (goal/03's 1,471 frames: 2,207 steps; README)
  epochs: 12.0
  min_steps: 600
  train: {steps: 2400, batch_size: 8, grad_accum: 1, lr: 2.0e-3, min_lr: 2.0e-4, warmup_steps: 25, weight_decay: 0.0,
          beta1: 0.9, beta2: 0.999, grad_clip: 1.0, optimizer: adamw, precision: 'no', checkpoint_every: 0,
          log_every: 10, seed: 0, num_threads: 1}
  compile: true         # one compile per worker process (seconds from inductor's cache after the first)

experts_stage:
  workers: 2
  tasks: null
  scene_init: false     # true: each scene's experts start from its multi-task adapter, not B = 0 (experts/scene.py)
  scene_init_steps: 3000  # the scene adapter's budget; the experts' loop settings otherwise

snapshots:              # App. E phase 2: resume phase 1 (weights + AdamW), 1e-5 -> 1e-7 over 500 steps
  every: 10
  train: {steps: 50, batch_size: 8, grad_accum: 1, lr: 1.0e-5, min_lr: 1.0e-7, warmup_steps: 0, weight_decay: 0.0,
          beta1: 0.9, beta2: 0.999, grad_clip: 1.0, optimizer: adamw, precision: 'no', checkpoint_every: 0,
          log_every: 5, seed: 0, num_threads: 1}

metanet:
  # the shapes below are read from the meta-dataset at training time (0: not set here)
  embed_dim: 0
  tokens: 0
  height: 0
  width: 0
  # paper (pi0.5): channels [168, 128, 128, 1024] -> 5929 tokens, heights [32, 32, 16, 16]
  channels: [32, 32, 32, 128]
  block_heights: [32, 32, 16, 16]
  kernel: 7
  dropout: 0.15
  scale_hidden: 256
  target: chunk         # chunk (paper §3.2) | residual (z-scored residual over the mean adapter)
  predict: ab           # ab | b (residual only: A fixed at the training mean, the shared A0)
  rescale: affine       # chunk only: affine (normed * sigma + mu) | paper (re-standardise each chunk first)
  pool: interp          # interp (paper) | mean (average every evidence position)
  decoder: conv         # conv (App. E blocks) | linear (task code -> one linear head)
  code_dim: 64          # linear decoder only
  shrink: none          # none | inner (pull toward the mean adapter by lam, chosen on an inner fold of training tasks)
  shrink_grid: [0.0, 0.5, 1.0, 1.5]
  shrink_tasks: 3       # inner tasks scored (offline action error on their training episodes)
  anchor: mean          # residual only: mean (the fold's mean adapter) | kernel (evidence-weighted mean of
                        #   the training tasks' adapters; the network learns the correction)
  bandwidth: 1.0        # kernel only: width x the median nearest-neighbour distance of the training evidence

embed:
  frames: 3             # K frames per evidence episode
  cameras: [image]      # image (agentview) and/or image2 (wrist)
  frame_choice: uniform
  batch_size: 8
  seed: 0

metadataset:
  rows_per_shard: 64
  folds: null           # all four: spatial, object, goal, 10

evidence:
  slice: both           # both | language | vision  (the paper's modality ablation)
  averaging: task       # task | dataset
  support: 1            # |S|
  noise: 0.05           # N(0, 0.05) on training embeddings

loss:
  mse: true
  scale: true
  cos: true
  lambda_scale: 1.0
  lambda_cos: 1.0
  criterion_weight: true
  functional: 0.0       # weight of the policy's flow-matching loss with the generated adapter (0: off)
  functional_batch: 8   # demo frames per task for it
  functional_tasks: 2   # samples of each meta-batch that get it

train_meta:             # App. E: AdamW (8-bit on GPU), lr 1e-4, wd 0.1, cosine, 500/5000 warm-up, batch 6 x 4, clip 1
  # CPU budget: 600 steps need lr 1e-3 (at the paper's 1e-4 the held-out cosine stays at 0.48)
  steps: 600
  batch_size: 6
  grad_accum: 1
  lr: 1.0e-3
  min_lr: 1.0e-5
  warmup_steps: 50
  weight_decay: 0.1
  beta1: 0.9
  beta2: 0.999
  grad_clip: 1.0
  optimizer: adamw
  precision: 'no'  # fp32; quoted, a bare no is YAML's false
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
  train: {steps: 600, batch_size: 8, grad_accum: 1, lr: 1.0e-3, min_lr: 1.0e-4, warmup_steps: 25, weight_decay: 0.0,
          beta1: 0.9, beta2: 0.999, grad_clip: 1.0, optimizer: adamw, precision: 'no', checkpoint_every: 0,
          log_every: 10, seed: 0, num_threads: 0}

evaluate:
  init_states: 2        # official init states per task (paper profile: 50); 2 x 7 goal tasks keeps
                        # the ~15 episodes per method of 3 x 5 tasks when the expert solved fewer
  replan_every: 5
  methods: null         # all six: base, expert, mean-adapter, nearest-neighbour, mt-vla, wizard
  workers: 2
  seed: 0
  videos_per_method: 1
  image_size: 64        # rendered at the policy's input size, like the demos
  ladder_train_tasks: 6 # training tasks (seeded sample) in the oracle ladder's reconstruction rows
  max_steps: null       # null: each suite's official horizon (220 / 280 / 300 / 520 steps)
  sample: zero          # each chunk's flow-matching start: zero (deterministic chunks; the tiny policy's experts
                        # succeed only so) | random (lerobot's N(0, I), the paper profile's): docs/results/closed-loop.md
  max_error_fraction: 0.1  # the stage fails when more than this fraction of episodes crashed

closed_loop:            # `make closed-loop`: DART demos, experts, base vs references vs expert on official init states
  suite: libero_goal
  tasks: [1, 7, 9]      # put the bowl on the stove, turn on the stove, put the wine bottle on the rack
  episodes_per_task: 50
  heldout: 2
  action_noise: 0.1     # DART noise on the executed arm actions; the labels stay the expert's
  expert_steps: 9000    # null: the experts section's per-frame budget
  init_states: 10
  max_steps: null       # null: the suite's official horizon
  sample: zero          # null: the evaluate section's (zero against random: docs/results/closed-loop.md)
  scales: [0.7, 0.5, 0.2]  # reference rows: each expert's update times s (generated updates measure ~0.2 of the experts')
  mean_of_others: true  # reference row: the mean of the other tasks' experts (the mean adapter, this task left out)

warmstart:              # `make warmstart FOLD=...`: held-out tasks fine-tuned from the generated adapter and from the standard init
  steps: null           # null: each task's expert budget (the experts section's)
  every: 25             # score the offline action error every this many steps
  workers: 2            # runs in parallel, 1 thread each

data_efficiency:        # `make data-efficiency FOLD=...`: the meta-network on seeded fractions of the fold's training tasks
  fractions: [0.25, 0.5, 0.75, 1.0]
  seeds: [0, 1]         # one subset per seed (fraction 1: the whole fold, once)
  init_states: 2        # each held-out task rolled out from this many official init states per adapter (the evaluate section's episode settings); 0: offline only

workers:                # where the stages' jobs run: demos, experts, snapshots, evaluate, closed_loop, warmstart (README: on a cluster)
  backend: local        # local: processes on this machine (each stage's `workers` count); ray: tasks on a Ray cluster
  address: ""           # ray: the cluster to join (auto, ray://head:10001); "": a private Ray instance on this machine
  max_retries: 2        # ray: reruns of a job whose worker or node died
  resources: {cpus: 1, gpus: 0, memory_gb: 0}  # ray: each job's request (memory 0: none)
  stages: {}            # ray: a stage's own request, e.g. {experts: {cpus: 4, gpus: 1, memory_gb: 24}}
