# PointMassPush frames (uint8 images + 8-D state), random or scripted-expert rollouts.
name: point_mass_frames
policy: random               # random | expert
size: 20000                  # frames
quick_size: 2000
image_size: 64
episode_steps: 50            # actions per episode (a new block/goal layout per episode)
frame_key: pixels
seed: 0
path: datasets/point_mass_frames_${data.policy}_${data.image_size}px_${data.size}_ep${data.episode_steps}_seed${data.seed}
