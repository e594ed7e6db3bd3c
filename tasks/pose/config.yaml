# Default run of tasks/pose: EPIO on generated rooms: 2 posed views + 1 image of unknown pose -> its
# world_from_cam; about 15 minutes on 2 cores (5000 training sets rendered first). Model: the stereo preset's
# frozen ImageNet EfficientNet-Lite0 features (no plane sweep: the query has no rays); the decoder works in
# the mean input camera's axes (decoder.frame: cameras), so the head starts at the reference guess and
# predicts the pose relative to it; the query image (ImageQueries: pooled features, no ray, no pose) also
# brings soft correspondences of its 6x6 cells in the input views (matching.correspondence_cells), supervised
# in training by where its GT depth puts each cell in the input views (task.correspondence_weight). At
# evaluation the head's pose is refined by photometric alignment of the image to the input views, lifted by
# the shipped stereo model's depth (task.refine; task.refine.depth=none: the head's pose as it is).
# `model=define task.jitter=true`: DeFiNe + CCJ.
model:
  preset: epio_stereo
  matching: {hypotheses: 0, correspondence_cells: 6}
  decoder: {query_pool: 4, frame: cameras, mlp_ratio: 4, num_heads: 4}
train:
  steps: 1900
  batch_size: 8
  lr: 4.0e-4
  checkpoint_every: 200
  max_minutes: 12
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
    train_scenes: 1000
    train_sets_per_scene: 5
    eval_scenes: 24
    eval_sets_per_scene: 2
  num_inputs: 2
  correspondence_weight: 0.1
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
