# BoxStacking weak-supervision pairs (write-up 002): D_f front, D_l left, D_r right, D_m mixed.
name: box_stacking
variant: D_f
size: 2500                   # pairs (write-up: 2500, 1598 of them action pairs)
quick_size: 300
image_size: 64
split: train
seed: 0
path: datasets/box_stacking_${data.variant}_${data.image_size}px_${data.size}_seed${data.seed}
