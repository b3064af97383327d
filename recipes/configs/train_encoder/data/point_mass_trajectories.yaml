# PointMassPush scripted-expert trajectories (write-up 000) for model=linearised.
name: point_mass_trajectories
size: 300                    # trajectories
quick_size: 40
image_size: 64
max_steps: 200
frame_key: observation       # observation (8-D state) | pixels
num_intermediate: 8          # frames N between start and goal per window
endpoint_window: 5           # start/goal within 5 frames of the trajectory's ends
steps_per_epoch: null        # null: windows' intermediate frames ~ the number of frames
seed: 0
path: datasets/point_mass_trajectories_${data.image_size}px_${data.size}_seed${data.seed}
