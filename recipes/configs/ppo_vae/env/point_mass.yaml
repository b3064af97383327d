# PointMassPush-v0 (write-up 000's env): a fast stand-in for tests and smoke runs.
name: PointMassPush
image_size: 36
kwargs:
  reward_type: dense
  terminate_on_success: true
  max_episode_steps: 50
test_kwargs: null            # no separate test split
success_threshold: null
