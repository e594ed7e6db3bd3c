"""Classical stereo at the photo's resolution: depth refined around a model's estimate by a plane sweep of
ZNCC costs and semi-global aggregation (:mod:`.refine`, :mod:`.matching`). Depends only on relative poses,
so it keeps a model's world-frame invariance."""
