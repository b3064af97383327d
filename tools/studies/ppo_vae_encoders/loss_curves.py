"""Per-epoch training loss of the session-10 screen candidates (their ``epochs.jsonl``).

    python tools/studies/ppo_vae_encoders/loss_curves.py runs/compare_encoders_s10 \\
        results/ppo_vae_encoders/s10/loss_curves.png
"""

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

runs, out = Path(sys.argv[1]), Path(sys.argv[2])
fig, ax = plt.subplots(figsize=(6, 3.5))
for log in sorted(runs.glob("*/epochs.jsonl")):
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    ax.plot(
        [r["epoch"] for r in rows], [r["loss"] for r in rows], marker=".", label=log.parent.name
    )
ax.set_xlabel("epoch")
ax.set_ylabel("training loss (per frame, epoch mean)")
ax.set_title("encoder screen, session 10: training loss per epoch")
ax.legend()
ax.grid(alpha=0.3)
fig.tight_layout()
out.parent.mkdir(parents=True, exist_ok=True)
fig.savefig(out, dpi=110)
print(out)
