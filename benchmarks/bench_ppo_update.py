"""PPO update time with a shared trunk: what train_ppo does against the plain TorchRL way.

Three ways to run write-up 001's update (2048-step batch, minibatch 1024, 10 epochs, GAE
each epoch) on KukaGrasp's 48x48 frames, timed one after the other in one process:

- ``plain``: ``ClipPPOLoss`` on the full actor and critic, so the actor, the critic and
  (fine-tuning) the VAE loss each run the encoder, and GAE runs the critic on every state
  and every next state (TorchRL's defaults; train_ppo before session 5);
- ``shared``: ``train_ppo(..., operator=...)``: the trunk runs once per minibatch, the loss
  is built on the heads and the VAE loss reuses the trunk's posterior;
- ``shared+values``: also :class:`~trl_staterep.rl.advantage.StepValues`, which gives GAE the
  next-state values by shifting the state values (the critic runs only on the next states
  that end an episode or the batch).

    python benchmarks/bench_ppo_update.py                       # finetune: conv VAE width 32
    python benchmarks/bench_ppo_update.py --arch cnn            # pixel baseline (NatureCNN)
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_staterep.modules.builder import build_decoder, build_encoder
from trl_staterep.objectives.vae import VAELoss
from trl_staterep.rl.advantage import StepValues
from trl_staterep.rl.advantage import make_gae as _gae
from trl_staterep.rl.collection import add_episode_stats
from trl_staterep.rl.config import PPOConfig
from trl_staterep.rl.envs import PPOEnvFactory
from trl_staterep.rl.models import make_ppo_models
from trl_staterep.rl.update import RepresentationAuxLoss, make_ppo_loss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", choices=["finetune", "cnn"], default="finetune")
    ap.add_argument("--frames", type=int, default=2048, help="steps per batch")
    ap.add_argument("--minibatch", type=int, default=1024)
    ap.add_argument("--epochs", type=int, default=2, help="epochs timed per round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best is kept)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    env = PPOEnvFactory("KukaGrasp", image_size=48, env_kwargs={"max_steps": 20})()
    enc_cfg = {"family": "conv", "latent_dim": 10, "image_size": 48, "width": 32}
    aux = aux_shared = None
    if args.arch == "finetune":
        enc = build_encoder(enc_cfg)
        dec = build_decoder({**enc_cfg, "family": "mlp", "width": 512, "depth": 1})
        m = make_ppo_models(env, "finetune", encoder=enc)
        aux = RepresentationAuxLoss(VAELoss(enc, dec, beta=0.1))
        aux_shared = RepresentationAuxLoss(
            VAELoss(enc, dec, beta=0.1), posterior_keys=m.posterior_keys
        )
    else:
        m = make_ppo_models(env, "cnn")
    cfg = PPOConfig(frames_per_batch=args.frames, minibatch_size=args.minibatch)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        # A real (short) rollout, tiled to the batch size: the update cost does not depend
        # on what the frames show.
        roll = add_episode_stats(env).rollout(64, m.actor, break_when_any_done=False)
    data = roll.repeat(args.frames // 64 + 1)[: args.frames].clone()
    # Frames along the trajectory: next[t] is root[t + 1] except where an episode ends.
    frames = torch.randint(0, 256, (args.frames + 1, *data["pixels"].shape[1:]), dtype=torch.uint8)
    data["pixels"], data["next", "pixels"] = frames[:-1], frames[1:].clone()
    ends = data["next", "done"].reshape(-1)
    data["next", "pixels"][ends] = torch.randint_like(data["next", "pixels"][ends], 0, 256)
    data.refine_names(..., "time")
    params = [
        p
        for p in {
            id(p): p
            for p in [
                *m.actor.parameters(),
                *m.critic.parameters(),
                *(aux.parameters() if aux else []),
            ]
        }.values()
    ]
    optim = torch.optim.Adam(params, lr=1e-4)

    full_loss, gae = make_ppo_loss(m.actor, m.critic, cfg)
    heads_loss, _ = make_ppo_loss(m.actor, m.critic, cfg, operator=m.operator)
    trunk = m.operator.module[0]

    step_values, gae_on_values = StepValues(m.critic), _gae(cfg, None)
    assert step_values.plan(data), "the synthetic trajectory should allow next-value reuse"

    def update(way: str) -> float:
        shared = way != "plain"
        t0 = time.perf_counter()
        for _ in range(args.epochs):
            with torch.no_grad():
                d = data.clone(False)
                d = gae_on_values(step_values(d)) if way == "shared+values" else gae(d)
            for idx in torch.randperm(args.frames).split(args.minibatch):
                batch = d[idx]
                if shared:
                    batch = trunk(batch)
                out = (heads_loss if shared else full_loss)(batch)
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                a = aux_shared if shared else aux
                if a is not None:
                    at = a(batch)
                    total = total + 1e-3 * (at["loss_reconstruction"] + at["loss_kl"])
                optim.zero_grad(set_to_none=True)
                total.backward()
                optim.step()
        return (time.perf_counter() - t0) / args.epochs

    ways = ("plain", "shared", "shared+values")
    best = dict.fromkeys(ways, float("inf"))
    update("plain")  # warm-up
    for r in range(args.rounds):
        for way in ways:
            best[way] = min(best[way], update(way))
        print(f"round {r + 1}: " + ", ".join(f"{w} {best[w]:.2f} s/epoch" for w in ways))
    print(
        f"{args.arch}: update of one {args.frames}-step batch ({cfg.epochs} epochs), critic on "
        f"{step_values.critic_rows} instead of {2 * args.frames} frames for GAE:"
    )
    for way in ways:
        print(
            f"  {way:14s} {best[way] * cfg.epochs:6.1f} s  speed-up {best['plain'] / best[way]:.2f}x"
        )


if __name__ == "__main__":
    main()
