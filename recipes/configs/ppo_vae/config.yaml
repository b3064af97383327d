# recipes/ppo_vae.py: PPO on compressed RGB for KukaGrasp (write-up 001).
#   python recipes/ppo_vae.py                         # frozen VAE latents, latent 10, beta 0.1
#   python recipes/ppo_vae.py encoder=none            # pixel baseline (CNN on pixels in [0, 1])
#   python recipes/ppo_vae.py encoder=none encoder.pixel_policy=mlp encoder.scale_pixels=false
#                                                     # the write-up's literal raw-pixel MLP
#   python recipes/ppo_vae.py encoder=finetune        # joint fine-tuning (PPO + VAE loss)
#   python recipes/ppo_vae.py preset=quick            # `make demo`: a few minutes end to end
#   python recipes/ppo_vae.py -m vae.latent_dim=1,2,3,4,5,7,10,25,100,1000 vae.beta=0.1,1,10 seed=0,1,2
#   python recipes/summarise_sweep.py multirun/ppo_vae/<date>   # figure-8 heat map + table
# A run lives in runs/ppo_vae/<run_name>; `resume=true` continues every stage of it.
defaults:
  - ppo_vae_schema
  - _self_
  - env: kuka
  - encoder: frozen
  - ppo: writeup001
  - collector: single
  - logger: default
  - preset: null

# Every key's type and default is a dataclass in trl_staterep/configs.py (PPOVAEConfig and the
# nodes it holds), so Hydra checks each value's type as it composes, and the range checks run
# before any stage: seed, resume, device, num_threads, progress, run_name, stop_after, and the
# nodes frames (stage 1: the VAE's frame dataset), vae (stage 2), ppo (stage 3, a PPOConfig),
# eval (stage 4). Override any of them on the command line, e.g. vae.latent_dim=25.
# run_name defaults to ${encoder.mode}-${env.name}-lat${vae.latent_dim}-beta${vae.beta}-seed${seed}
# (without -beta.. on encoder.checkpoint, whose VAE vae.beta never trained);
# stop_after=frames|encoder ends the run after that stage (the encoder then serves other runs
# through encoder.checkpoint=<run>/encoder/encoder.pt).

hydra:
  run:
    dir: runs/ppo_vae/${run_name}
  sweep:
    dir: multirun/ppo_vae/${now:%Y-%m-%d_%H-%M-%S}
    # The job number keeps sweep points apart when the swept key is not in run_name
    # (e.g. -m ppo.lr=1e-4,3e-4 or encoder.critic_detach=true,false): without it they shared one
    # folder, the second overwrote the first's .hydra/config.yaml and then stopped the sweep
    # on the first's checkpoints.
    subdir: ${run_name}-${hydra.job.num}
  job:
    chdir: false
