# @package _global_
# A few-minute smoke run: each dataset's own quick size, 2 epochs.
data:
  size: ${data.quick_size}
train:
  epochs: 2
  batch_size: 32
eval:
  samples: 256
