# Your own frames, from any env: a MemmapDataset folder (trl_staterep.data) or any
# TensorDict.memmap_ folder with one batch dimension, read as it is (nothing is generated).
#   python recipes/train_encoder.py model=vae data=frames data.path=/my/frames data.frame_key=pixels
# frame_key: uint8 images [N, H, W, C], float images [N, C, H, W] in [0, 1], or float
# vectors [N, D]. The encoder's input size is read from the frames.
name: frames
path: null                   # the dataset folder (required: data.path=...)
frame_key: pixels
state_key: state             # ground truth for the final metrics, used if present
size: null                   # the first `size` rows (at most the dataset's); null: every row
quick_size: 2000
