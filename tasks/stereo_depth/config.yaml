# Default run of tasks/stereo_depth: EPIO (stereo CPU preset: ImageNet EfficientNet-Lite0 features,
# plane-sweep costs at the queries) on generated photo-like scenes, about 15 minutes on 2 cores including
# data generation. `model=define_stereo task.jitter=true` gives the DeFiNe+CCJ baseline.
model: epio_stereo
train:
  steps: 1200
  batch_size: 4
  lr: 2.0e-4
  checkpoint_every: 250
  max_minutes: 11.5   # stop early on a slower machine; the evaluation still runs
eval:
  random_frames: 3
  batch_size: 2
  previews: 2
task:
  data:
    source: synthetic
    height: 96
    width: 128
    train_scenes: 150
    train_sets_per_scene: 6
    eval_scenes: 10
    eval_sets_per_scene: 2
  train_queries: 768
  virtual_views: 1
  virtual_queries: 512
presets:
  # the shipped weights (docs/models.md): `equiperceiver run tasks/stereo_depth --preset pretrain --out runs/stereo-epio`;
  # DeFiNe+CCJ with the same data and budget: add `model=define_stereo task.jitter=true`
  pretrain:
    train: {steps: 5000, checkpoint_every: 250, max_minutes: 0}
    eval: {random_frames: 3, previews: 4}
    task:
      data: {train_scenes: 320, train_sets_per_scene: 4, eval_scenes: 20, eval_sets_per_scene: 2}
  # the second stage of the shipped weights (docs/models.md): the cost aggregation fine-tuned from the first
  # stage at 192x256 and its 0.75x / 0.5x sizes; add `train.init_from=RUN` (the first stage's run folder)
  aggregate:
    model: {matching: {aggregation: 64}}
    train: {steps: 3000, lr: 1.0e-4, checkpoint_every: 250, max_minutes: 0}
    eval: {random_frames: 3, previews: 4}
    task:
      data: {height: 192, width: 256, train_scenes: 320, train_sets_per_scene: 4, eval_scenes: 20,
             eval_sets_per_scene: 2}
      train_scales: [1.0, 0.75, 0.5]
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
      # plain rooms: the 3-step smoke model's depth must stay consistent enough for the reconstruct smoke test
      data: {height: 32, width: 32, train_scenes: 2, train_sets_per_scene: 2, eval_scenes: 1, eval_sets_per_scene: 2,
             photo_like: false}
      train_queries: 64
      virtual_queries: 32
