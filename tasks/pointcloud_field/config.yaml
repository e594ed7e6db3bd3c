# Default run of tasks/pointcloud_field: EPIO on point clouds (tokens Y^l(p - p̄) + normals as type 1),
# queries 3D points, output occupancy; generated trimesh primitives; about 9 minutes on 2 cores.
# `model=define` gives the non-equivariant baseline (Fourier features of absolute coordinates).
model:
  preset: epio
  # query_neighbours: each query also sees its 8 nearest input points (distances, offsets along their normals)
  points: {radial_scalars: 8, radial_max: 1.0, query_neighbours: 8}
  max_tokens: 0
  # the paper's layer norm on the point tokens (measured with it; rms conditions the untrained smoke frame worse)
  token_norm: layer
train:
  steps: 2000
  batch_size: 8
  lr: 5.0e-4
  checkpoint_every: 500
  max_minutes: 8
eval:
  random_frames: 2
  batch_size: 4
  previews: 1
task:
  data:
    train_shapes: 256
    eval_shapes: 24
  cloud_points: 512
  train_queries: 1024
  grid: 32
presets:
  smoke:
    model:
      num_latents: 8
      hidden_irreps: "16x0e+8x1o+8x2e+8x4e+8x8e"
      num_self_attention: 1
      decoder: {width: 32}
    # lr: a few steps must move the field off its initialisation so that it has a 0.5 level (a mesh)
    train: {steps: 3, batch_size: 2, lr: 3.0e-3, checkpoint_every: 2, max_minutes: 0}
    eval: {random_frames: 2, batch_size: 2, previews: 1}
    task:
      data: {train_shapes: 4, eval_shapes: 2}
      cloud_points: 128
      query_pool: 512
      train_queries: 128
      eval_queries: 512
      grid: 12
      surface_samples: 1024
