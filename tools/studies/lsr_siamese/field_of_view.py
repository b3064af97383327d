# ruff: noqa  -- one-off study script (results/lsr_box_stacking.md): D_f frames with the 64 px Siamese field of view
# LSR_DATA_ROOT=/work/lsr_data PYTHONPATH=$PWD python tools/studies/lsr_siamese/field_of_view.py OUT.png
import sys, numpy as np, matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from study_data import pairs

td = pairs("D_f", "train")
im = td["image1"][:12].numpy()
st = td["state1"][:12].numpy()
fig, axs = plt.subplots(2, 6, figsize=(12, 4.4))
for a, x, s in zip(axs.flat, im, st):
    a.imshow(x)
    a.axvline(53.5, c="r", lw=0.8)
    a.axhline(53.5, c="r", lw=0.8)
    a.set_title(str(s), fontsize=8)
    a.set_xticks([])
    a.set_yticks([])
fig.suptitle(
    "D_f training images (64 px, heights left/middle/right); red: the Siamese net (pool=flatten) sees only pixels left of / above the lines (0-53)",
    fontsize=9,
)
fig.tight_layout()
fig.savefig(sys.argv[1], dpi=80)
