# Profile `paper` (GPU): the real pi0.5 checkpoint and LeRobot LIBERO data from local paths,
# the paper's hyper-parameters and the full 50-init-state protocol. Deep-merged over default.
# Set the two paths below to your local copies before `wizard profile paper`.
backbone:
  kind: pretrained
  checkpoint: /data/pi05_base          # a lerobot pi0.5 checkpoint directory (with tokenizer/)
  image_size: 224
  chunk_size: 50
  n_action_steps: 50
  tokenizer_max_length: 200
  dtype: bfloat16
sim: {reflections: true, render_mesh_faces: 0}  # the simulator's own look and meshes (GPU rendering is cheap)
lora: {rank: 16, alpha: 16.0, dropout: 0.0, targets: all-linear, init: gaussian}
demos:
  source: lerobot
  root: /data/libero_lerobot            # a LeRobot-format LIBERO dataset (all four suites)
  episodes_per_task: 50
  image_size: 224
  heldout: 5
  evidence: 5
pretrain:
  compile: false
  train: {steps: 1, batch_size: 1, warmup_steps: 0}  # unused: a pretrained backbone is loaded
experts:                                # App. E phase 1
  image_shift: 0
  compile: false                        # torch.compile is measured on the CPU default only
  epochs: null                          # a fixed step budget (the CPU default's per-frame one is off)
  min_steps: 0
  train: {steps: 10000, batch_size: 32, lr: 5.0e-5, min_lr: 0.0, warmup_steps: 25, beta1: 0.9, beta2: 0.999,
          grad_clip: 1.0, optimizer: adamw8bit, precision: bf16, checkpoint_every: 1000, log_every: 50, num_threads: 0}
experts_stage: {workers: 1}
snapshots:                              # App. E phase 2
  every: 25
  train: {steps: 500, batch_size: 32, lr: 1.0e-5, min_lr: 1.0e-7, warmup_steps: 0, grad_clip: 1.0,
          optimizer: adamw8bit, precision: bf16, checkpoint_every: 0, log_every: 25, num_threads: 0}
embed: {frames: 3, cameras: [image], frame_choice: uniform, batch_size: 8}
metanet:                                # App. E architecture
  channels: [168, 128, 128, 1024]
  block_heights: [32, 32, 16, 16]
  kernel: 7
  dropout: 0.15
  scale_hidden: 1024
  target: chunk                         # §3.2: normalised tokens + predicted scales
  predict: ab
  rescale: affine
  pool: interp
  decoder: conv
train_meta:                             # App. E optimisation table
  steps: 5000
  batch_size: 6
  grad_accum: 4
  lr: 1.0e-4
  warmup_steps: 500
  weight_decay: 0.1
  grad_clip: 1.0
  optimizer: adamw8bit                  # App. E; needs the cuda extra (bitsandbytes)
  precision: bf16
  checkpoint_every: 500
mt_vla:
  image_shift: 0
  compile: false
  train: {steps: 10000, batch_size: 32, lr: 5.0e-5, min_lr: 0.0, warmup_steps: 25, optimizer: adamw8bit,
          precision: bf16, checkpoint_every: 1000, log_every: 50}
evaluate:
  init_states: 50
  replan_every: 5
  workers: 8
  image_size: 256
  sample: random        # lerobot's N(0, I) flow start, as pi0.5 is trained and openpi evaluates it
warmstart: {every: 500, workers: 1}                # the experts' 10,000 steps, scored every 500
