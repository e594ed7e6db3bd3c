# Default run of tasks/pose: EPIO (CPU preset) on generated rooms: 2 posed views + 1 image of unknown
# pose -> its world_from_cam; about 5 minutes on 2 cores. The query is the image's pooled backbone
# features (the task's queries are ImageQueries), so it carries no pose. `model=define task.jitter=true`: DeFiNe + CCJ.
model:
  preset: epio
  decoder: {query_pool: 4}
train:
  steps: 800
  batch_size: 8
  lr: 4.0e-4
  checkpoint_every: 200
  max_minutes: 4
eval:
  random_frames: 2
  batch_size: 8
  previews: 1
task:
  data:
    source: synthetic
    height: 64
    width: 80
    num_extra_views: 1
    train_scenes: 60
    train_sets_per_scene: 4
    eval_scenes: 8
    eval_sets_per_scene: 2
  num_inputs: 2
presets:
  smoke:
    model:
      num_latents: 8
      hidden_irreps: "16x0e+8x1o+8x2e+8x4e+8x8e"
      num_self_attention: 1
      backbone: {widths: [8, 8, 8, 8]}
      decoder: {width: 32, query_pool: 2}
      max_tokens: 256
    train: {steps: 3, batch_size: 2, checkpoint_every: 2, max_minutes: 0}
    eval: {random_frames: 2, batch_size: 2, previews: 1}
    task:
      data: {height: 32, width: 32, train_scenes: 2, train_sets_per_scene: 1, eval_scenes: 1, eval_sets_per_scene: 2}
