"""Ablation behind results/linearised.md's "image models" table (issue 13, Part 1, item 2).

Why did the linearised image model not learn PointMassPush's objects? Trains one linearised
model (LinearisedVAELoss, Algorithm 1 windows, the recipe's conv net and datasets) with a plain
Adam loop and prints the held-out progress Spearman every `every` steps. Run from the repo root
after `python recipes/linearised.py "stages=[data]"` (the datasets under datasets/linearised;
add `data.image_size=64` for `size=64`):

    python tools/studies/linearised/pixel_ablation.py NAME norm=batch steps=2000
    keys: size width lik(bernoulli|gaussian) fg(foreground weight) steps batch lr every latent
          ends(0|1: also reconstruct the endpoints) norm(none|batch) content(SSIM weight)
          ew(endpoint window; 200 = any two frames) key(pixels|observation)
"""

import os
import sys
import time

import torch
import torch.nn.functional as F

from trl_staterep.data import point_mass_trajectories
from trl_staterep.eval import progress_correlation
from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives import LinearisedVAELoss
from trl_staterep.training import WindowData, encoder_config
from trl_staterep.transforms.image import to_float_chw

torch.set_num_threads(1)

name = sys.argv[1]
a = dict(kv.split("=") for kv in sys.argv[2:])
size = int(a.get("size", 32))
width = int(a.get("width", 16))
lik = a.get("lik", "bernoulli")
fg = float(a.get("fg", 0))
steps = int(a.get("steps", 1500))
batch = int(a.get("batch", 16))
lr = float(a.get("lr", 1e-3))
every = int(a.get("every", 250))
latent = int(a.get("latent", 64))
ends = a.get("ends", "0") == "1"
norm = a.get("norm", "none")
content = float(a.get("content", 0))
ntrain = int(a.get("ntrain", 300))
key = a.get("key", "pixels")
root = "datasets/linearised"
train = point_mass_trajectories(
    f"{root}/train_{size}px_{ntrain}_seed0_max200", ntrain, image_size=size, seed=0, progress=False
)
test = point_mass_trajectories(
    f"{root}/test_{size}px_50_seed1000000_max200", 50, image_size=size, seed=1000000, progress=False
)
torch.manual_seed(0)
data = WindowData(
    train,
    frame_key=key,
    batch_size=batch,
    num_intermediate=8,
    endpoint_window=int(a.get("ew", 5)),
    seed=0,
)
cfg = encoder_config(
    {
        "family": "auto",
        "latent_dim": latent,
        "stochastic": False,
        "width": width,
        "decoder_width": width,
        **({"norm": norm} if key == "pixels" else {}),
    },
    data.input_fields(),
)
enc, dec = build_encoder(cfg), build_decoder(cfg)
loss = LinearisedVAELoss(
    enc,
    dec,
    deterministic=True,
    likelihood=lik if key == "pixels" else None,
    include_endpoints=ends,
    content_weight=content,
    content="ssim",
)
# background: per-pixel median over training frames
mask = train["mask"].bool()
frames = torch.as_tensor(train["pixels"][mask][::7])
bg = to_float_chw(frames, key="pixels").median(0).values
opt = torch.optim.Adam(list(enc.parameters()) + list(dec.parameters()), lr=lr)
lengths = test["length"].tolist()
if key == "pixels":
    trajs = [
        to_float_chw(torch.as_tensor(test["pixels"][i, : lengths[i]]), key="pixels")
        for i in range(50)
    ]
else:
    trajs = [torch.as_tensor(test["observation"][i, : lengths[i]]).float() for i in range(50)]


def evaluate():
    enc.eval()
    with torch.no_grad():
        zs = [enc(t) for t in trajs]
    enc.train()
    pc = progress_correlation(zs)
    return pc["spearman_mean"], pc["falling_fraction_mean"]


if fg > 0:
    # foreground-weighted reconstruction: replace recon by a weighted per-pixel NLL
    orig = loss.recon.forward

    def weighted(output, target, event_ndim=None):
        w = 1.0 + fg * ((target - bg).abs().amax(-3, keepdim=True) > 0.1).float()
        if lik == "bernoulli":
            e = F.binary_cross_entropy_with_logits(output, target, reduction="none")
        else:
            e = 0.5 * (target - output) ** 2 / 0.05
        nll = (e * w).sum((-3, -2, -1))
        out = orig(output, target, event_ndim)
        out["nll"] = nll
        return out

    loss.recon.forward = weighted
t0 = time.time()
step = 0
epoch = 0
while step < steps:
    for b in data.batches(epoch):
        out = loss(b)
        total = out["loss_reconstruction"] + out.get("loss_content", 0)
        opt.zero_grad()
        total.backward()
        opt.step()
        step += 1
        if step % every == 0 or step == steps:
            s, f = evaluate()
            print(
                f"{name} step {step} loss {float(total.detach()):.1f} mse {float(out['mse_intermediate']):.5f} spearman {s:.3f} falling {f:.3f} t {time.time() - t0:.0f}s",
                flush=True,
            )
        if step >= steps:
            break
    epoch += 1
os.makedirs("runs", exist_ok=True)
torch.save(
    {"enc": enc.state_dict(), "dec": dec.state_dict(), "cfg": cfg.to_dict()},
    f"runs/pixel_ablation_{name}.pt",
)
