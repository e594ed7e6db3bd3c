# Default run of tasks/novel_view_depth: EPIO (stereo CPU preset: ImageNet EfficientNet-Lite0 features and
# plane-sweep costs of the target's rays in the input views), 2 input views -> depth of a third camera, on
# generated rooms; about 12 minutes on 2 cores. `model=define_stereo task.jitter=true` gives DeFiNe + CCJ;
# `task.num_inputs=3` (or 4) uses more input views for the same query camera.
model: epio_stereo
train:
  steps: 1500
  batch_size: 4
  lr: 4.0e-4
  checkpoint_every: 200
  max_minutes: 10   # stop early on a slower machine; the evaluation still runs
eval:
  random_frames: 2
  batch_size: 4
  previews: 1
task:
  data:
    source: synthetic
    height: 64
    width: 80
    num_extra_views: 3
    train_scenes: 200   # 600 camera sets: with 120 the model memorised them (0.93x the constant on fresh scenes)
    train_sets_per_scene: 3
    eval_scenes: 24
    eval_sets_per_scene: 2
  num_inputs: 2
  target_queries: 1024
  input_queries: 256
presets:
  smoke:
    model:
      num_latents: 8
      hidden_irreps: "16x0e+8x1o+8x2e+8x4e+8x8e"
      num_self_attention: 1
      backbone: {widths: [8, 8, 8, 8]}
      decoder: {width: 32}
      max_tokens: 256
    train: {steps: 3, batch_size: 2, checkpoint_every: 2, max_minutes: 0}
    eval: {random_frames: 2, batch_size: 2, previews: 1}
    task:
      data: {height: 32, width: 32, num_extra_views: 1, train_scenes: 2, train_sets_per_scene: 1, eval_scenes: 1, eval_sets_per_scene: 2}
      target_queries: 64
      input_queries: 32
