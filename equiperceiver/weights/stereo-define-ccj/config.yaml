task: stereo_depth
task_source: ''
run:
  model:
    preset: define_stereo
    matching:
      aggregation: 64
  train:
    steps: 2500
    batch_size: 4
    lr: 0.0001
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
    checkpoint_every: 250
    max_minutes: 0.0
    num_workers: 0
    device: auto
    threads: 1
    init_from: pretrained:stereo-define-ccj
  eval:
    random_frames: 3
    translation_scale: 2.0
    batch_size: 2
    max_batches: 0
    previews: 4
    seed: 1234
  task:
    data:
      source: synthetic
      eval_source: synthetic
      height: 384
      width: 512
      hfov_deg: 60.0
      num_extra_views: 0
      train_scenes: 320
      train_sets_per_scene: 2
      eval_scenes: 20
      eval_sets_per_scene: 2
      seed: 0
      eval_seed: 100000
      photo_like: true
    train_queries: 768
    train_scales:
    - 1.0
    - 0.75
    - 0.5
    train_crop:
    - 192
    - 256
    eval_stride: 1
    external_max_pairs: 200
    min_depth: 0.1
    max_depth: 10.0
    virtual_views: 1
    virtual_queries: 512
    virtual_weight: 0.2
    virtual_rotation_deg: 5.0
    virtual_translation: 0.15
    confidence: true
    confidence_weight: 0.1
    jitter: true
    jitter_rotation_deg: 20.0
    jitter_translation: 0.5
    augment:
      enabled: true
      p_none: 0.1
      brightness: 0.25
      contrast: 0.25
      saturation: 0.3
      hue: 0.02
      gamma_range:
      - 0.8
      - 1.25
      p_blur: 0.3
      blur_sigma_range:
      - 0.3
      - 1.2
      noise_std_range:
      - 0.0
      - 0.02
      shot_noise_range:
      - 0.0
      - 0.03
      p_jpeg: 0.5
      jpeg_quality_range:
      - 30
      - 95
model:
  kind: define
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
    num_heads: 1
    mlp_ratio: 1
    frame_channels: 0
    frame: learned
    query_pool: 4
    query_chunk: 8192
  matching:
    hypotheses: 32
    channels: 32
    correspondence_cells: 0
    min_depth: 0.25
    max_depth: 10.0
    aggregation: 64
  num_latents: 64
  hidden_irreps: 64x0e+16x1o+8x2e+8x4e+8x8e
  num_self_attention: 2
  cross_heads: 1
  self_heads: 8
  mlp_ratio: 1
  attention: equivariant
  sphere_grid:
    resolution: 0
  nonlinearity: vector_neuron
  activation: gelu
  norm_mode: layer
  token_norm: rms
  geometric_latent: true
  max_tokens: 1024
train_statistics:
  median_depth: 2.2032551765441895
exported_from: /tmp/c6/define/checkpoint
inference:
  query_stride: 2
  size:
  - 192
  - 256
