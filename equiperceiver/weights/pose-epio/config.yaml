task: pose
task_source: ''
run:
  model:
    preset: epio_stereo
    matching:
      hypotheses: 0
      correspondence_cells: 6
    decoder:
      query_pool: 4
      frame: cameras
      mlp_ratio: 4
      num_heads: 4
  train:
    steps: 1900
    batch_size: 8
    lr: 0.0004
    betas:
    - 0.9
    - 0.999
    weight_decay: 0.0001
    lr_halve_every: 0
    warmup_steps: 0
    grad_clip: 1.0
    bf16: false
    seed: 0
    log_every: 10
    checkpoint_every: 200
    max_minutes: 12.0
    num_workers: 0
    device: auto
    threads: 1
    init_from: ''
  eval:
    random_frames: 2
    translation_scale: 2.0
    batch_size: 8
    max_batches: 0
    previews: 1
    seed: 1234
  task:
    data:
      source: synthetic
      eval_source: synthetic
      height: 64
      width: 80
      hfov_deg: 60.0
      num_extra_views: 1
      train_scenes: 1000
      train_sets_per_scene: 5
      eval_scenes: 24
      eval_sets_per_scene: 2
      seed: 0
      eval_seed: 300000
      photo_like: false
    num_inputs: 2
    translation_weight: 1.0
    correspondence_weight: 0.1
    swap_roles: 0.0
    jitter: false
    jitter_rotation_deg: 20.0
    jitter_translation: 0.5
model:
  kind: epio
  points:
    radial_scalars: 8
    radial_max: 1.0
    query_neighbours: 0
  backbone:
    kind: efficientnet_lite0
    widths:
    - 16
    - 32
    - 48
    - 64
    blocks_per_stage: 1
    norm: group
    weights: null
    pretrained: true
    trainable: none
    project: 128
  encoding:
    kind: sh
    sh_orders:
    - 1
    - 2
    - 4
    - 8
    radial: power
    num_radial: 2
    radial_max: 2.0
    origin_bands: 20
    origin_max_frequency: 10.0
    ray_bands: 10
    ray_max_frequency: 10.0
  decoder:
    kind: canonical
    width: 128
    num_heads: 4
    mlp_ratio: 4
    frame_channels: 0
    frame: cameras
    query_pool: 4
    query_chunk: 8192
  matching:
    hypotheses: 0
    channels: 32
    correspondence_cells: 6
    min_depth: 0.25
    max_depth: 10.0
  num_latents: 64
  hidden_irreps: 64x0e+16x1o+8x2e+8x4e+8x8e
  num_self_attention: 2
  cross_heads: 1
  self_heads: 8
  mlp_ratio: 1
  attention: equivariant
  nonlinearity: vector_neuron
  activation: gelu
  norm_mode: layer
  token_norm: rms
  geometric_latent: true
  max_tokens: 1024
train_statistics: {}
exported_from: /work/runs/pose_final/checkpoint
