task: pointcloud_field
task_source: ''
run:
  model:
    preset: epio
    points:
      radial_scalars: 8
      radial_max: 1.0
      query_neighbours: 8
    max_tokens: 0
    token_norm: layer
  train:
    steps: 2000
    batch_size: 8
    lr: 0.0005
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
    checkpoint_every: 500
    max_minutes: 8.0
    num_workers: 0
    device: auto
    threads: 1
  eval:
    random_frames: 2
    translation_scale: 2.0
    batch_size: 4
    max_batches: 0
    previews: 1
    seed: 1234
  task:
    data:
      kinds:
      - box
      - ellipsoid
      - cylinder
      - capsule
      - cone
      - torus
      min_size: 0.3
      max_size: 1.0
      max_offset: 1.0
      train_shapes: 256
      eval_shapes: 24
      seed: 0
      eval_seed: 400000
    cloud_points: 512
    normals: true
    noise: 0.005
    query_pool: 8192
    train_queries: 1024
    near_surface_std: 0.05
    padding: 0.1
    eval_queries: 8192
    grid: 32
    surface_samples: 8192
    threshold: 0.5
model:
  kind: epio
  points:
    radial_scalars: 8
    radial_max: 1.0
    query_neighbours: 8
  backbone:
    kind: resnet
    widths:
    - 16
    - 32
    - 48
    - 64
    blocks_per_stage: 1
    norm: group
    weights: null
    pretrained: true
    trainable: all
    project: 0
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
    query_pool: 4
    query_chunk: 8192
  matching:
    hypotheses: 0
    channels: 32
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
  token_norm: layer
  max_tokens: 0
train_statistics:
  inside_fraction: 0.28735923767089844
exported_from: /tmp/pf/final/checkpoint
