# KukaGrasp 48x48 camera frames with a random policy (write-up 001 trained on PPO frames).
name: kuka_frames
policy: random
size: 10000                  # frames
quick_size: 600
image_size: 48
episode_steps: 20            # the env truncates at max_steps=20 itself
frame_key: pixels
env_kwargs: {}
seed: 0
path: datasets/kuka_frames_${data.policy}_${data.image_size}px_${data.size}_seed${data.seed}
