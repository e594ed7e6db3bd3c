# Default run of the surface_normals example task (EPIO CPU preset, generated rooms).
model: epio
train: {steps: 300, batch_size: 4, checkpoint_every: 100, max_minutes: 3}
eval: {random_frames: 2, batch_size: 2, previews: 1}
task:
  height: 48
  width: 64
  train_scenes: 20
  train_sets_per_scene: 2
  eval_scenes: 4
  eval_seed: 500000
  train_queries: 512
presets:
  smoke:
    model:
      num_latents: 8
      hidden_irreps: "16x0e+8x1o+8x2e+8x4e+8x8e"
      num_self_attention: 1
      backbone: {widths: [8, 8, 8, 8]}
      decoder: {width: 32}
      max_tokens: 256
    train: {steps: 2, batch_size: 2, checkpoint_every: 0, max_minutes: 0}
    eval: {random_frames: 1, batch_size: 2, previews: 1}
    task: {height: 32, width: 32, train_scenes: 2, eval_scenes: 1, train_queries: 64}
