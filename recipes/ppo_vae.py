"""PPO on compressed RGB for KukaGrasp (write-up 001).

Not built yet: the recipe arrives with its own issue (PPO on VAE latents, pixel baseline,
joint fine-tuning, sweeps). Until then this entry point says so instead of faking a run.
"""

import sys

if __name__ == "__main__":
    sys.stderr.write(
        "recipes/ppo_vae.py: not yet implemented -- the PPO-on-VAE-latents recipe lands with "
        "its own issue. The environments are ready: see README.md, 'Environments'.\n"
    )
    sys.exit(2)
