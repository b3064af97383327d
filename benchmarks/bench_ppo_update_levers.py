"""PPO update phase on PointMassPush state: session 12's levers one by one, and SB3's train().

One 2048-step batch (1 env, write-up 001's settings: minibatch 1024, 10 epochs, [64, 64] tanh
heads), ``train_ppo``'s update phase as it runs it (per epoch: ``StepValues`` + GAE, then
every minibatch's ``PPOUpdate.step`` with ``add_metrics``), timed in these forms from the
same initial weights and seed, interleaved over ``--rounds`` rounds in one process (best of
``--inner`` runs per form and round):

- ``before``: main before session 12: ``ClipPPOLoss(functional=True)``, torch's foreach
  Adam, the epoch's batch copied into a ``TensorDictReplayBuffer`` and sampled from it;
- ``+nofunc``: ``before`` with ``ClipPPOLoss(functional=False)`` (the modules called as they
  are);
- ``+flat``: ``before`` with the flat Adam (``FlatOptimizer``);
- ``+direct``: ``before`` with :class:`~trl_staterep.rl.loop.EpochMinibatches` (the batch
  indexed with the sampler's permutation);
- ``s12``: all three (the library at the end of session 12);
- ``after``: the library as it is: ``s12`` plus the entropy term without a graph at
  ``entropy_coeff=0`` (session 13; ``make_ppo_loss``).

Every round asserts that each form's final weights and summed metrics equal ``before``'s
(``torch.equal`` / ``==``) and that the RNG state after the phase is the same. With ``--sb3``
(SB3 on the path), SB3's ``PPO.train()`` on a 2048-step rollout of the same env and settings
is timed in the same rounds.

    PYTHONPATH=$PWD:/tmp/sb3 python benchmarks/bench_ppo_update_levers.py --rounds 7 --sb3
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
FORMS = ("before", "+nofunc", "+flat", "+direct", "s12", "after")


def main() -> None:
    import logging

    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.objectives import ClipPPOLoss

    from trl_staterep.envs import make_env
    from trl_staterep.rl.advantage import StepValues, make_gae
    from trl_staterep.rl.collection import add_episode_stats
    from trl_staterep.rl.config import PPOConfig
    from trl_staterep.rl.loop import EpochMinibatches
    from trl_staterep.rl.models import make_ppo_models
    from trl_staterep.rl.update import PPOUpdate, add_metrics, make_adam, param_groups

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=2048)
    ap.add_argument("--inner", type=int, default=3, help="runs per form and round, best kept")
    ap.add_argument("--sb3", action="store_true", help="also time SB3's PPO.train()")
    ap.add_argument("--clock", choices=["cpu", "wall"], default="cpu")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    clock = time.process_time if args.clock == "cpu" else time.perf_counter

    torch.manual_seed(0)
    env = add_episode_stats(make_env("PointMassPush", pixels=False))
    models0 = make_ppo_models(env, "frozen", latent_key="observation")
    with torch.no_grad():
        data0 = env.rollout(args.frames, models0.actor, break_when_any_done=False)
    data0.refine_names("time")
    cfg = PPOConfig(frames_per_batch=args.frames, minibatch_size=1024, epochs=10, lr=1e-4)

    def plain_loss(m, functional: bool):
        """TorchRL's own ClipPPOLoss with cfg's settings."""
        return ClipPPOLoss(
            actor_network=m.actor,
            critic_network=m.critic,
            clip_epsilon=cfg.clip_epsilon,
            entropy_bonus=True,
            entropy_coeff=cfg.entropy_coeff,
            critic_coeff=cfg.critic_coeff,
            loss_critic_type=cfg.loss_critic_type,
            normalize_advantage=cfg.normalize_advantage,
            clip_value=cfg.clip_value,
            functional=functional,
        )

    def build(form: str):
        m = copy.deepcopy(models0)
        update = PPOUpdate(m.actor, m.critic, cfg)
        if form in ("before", "+flat", "+direct"):  # the functional loss of main
            update.loss = plain_loss(m, functional=True)
        if form == "s12":  # session 12's loss: ClipPPOLoss itself, not functional
            update.loss = plain_loss(m, functional=False)
        groups = param_groups(update.loss, None, None, cfg)
        if form in ("before", "+nofunc", "+direct"):  # torch's foreach Adam of main
            update.optimizer = torch.optim.Adam(
                groups, eps=cfg.adam_eps, weight_decay=cfg.weight_decay, foreach=True
            )
        else:
            update.optimizer = make_adam(groups, cfg)
        if form in ("+direct", "s12", "after"):
            batches = EpochMinibatches(cfg.frames_per_batch, cfg.minibatch_size, "cpu")
            epoch = batches.epoch
        else:
            buffer = TensorDictReplayBuffer(
                storage=LazyTensorStorage(cfg.frames_per_batch),
                sampler=SamplerWithoutReplacement(),
                batch_size=cfg.minibatch_size,
            )

            def epoch(d):
                buffer.extend(d.reshape(-1))
                yield from buffer

        return m, update, epoch

    def phase(form: str, seed: int):
        m, update, epoch = build(form)
        step_values, gae = StepValues(m.critic), make_gae(cfg, None)
        data = data0.clone()
        reuse = step_values.plan(data)
        data = data.select(*update.update_keys(), strict=False)
        torch.manual_seed(seed)
        sums: dict[str, float] = {}
        t0 = clock()
        for _ in range(cfg.epochs):
            with torch.no_grad():
                data = gae(step_values(data)) if reuse else update.advantage(data)
            for batch in epoch(data):
                add_metrics(sums, update.step(batch))
        dt = clock() - t0
        params = [p.detach().clone() for p in [*m.actor.parameters(), *m.critic.parameters()]]
        return dt, params, sums, torch.get_rng_state()

    sb3_train = None
    if args.sb3:
        import bench_ppo_sb3 as b

        model = b.sb3_model("pointmass", "env", 1, args.frames, 1024, 10)
        model.learn(total_timesteps=args.frames)  # fills the rollout buffer (and trains once)

        def sb3_train() -> float:
            t0 = clock()
            model.train()
            return clock() - t0

    for form in FORMS:
        phase(form, 0)  # warm-up
    times: dict[str, list[float]] = {f: [] for f in (*FORMS, "sb3")}
    for r in range(args.rounds):
        best = {}
        for form in FORMS:
            runs = [phase(form, r) for _ in range(args.inner)]
            best[form] = min(runs, key=lambda x: x[0])
            times[form].append(best[form][0])
        _, p_ref, s_ref, rng_ref = best["before"]
        for form in FORMS[1:]:
            _, p, s, rng = best[form]
            same = (
                all(torch.equal(a, b) for a, b in zip(p, p_ref, strict=True))
                and s == s_ref
                and torch.equal(rng, rng_ref)
            )
            if not same:
                raise SystemExit(f"round {r + 1}: {form}'s weights, metrics or RNG differ")
        line = ", ".join(f"{f} {times[f][-1]:.4f}" for f in FORMS)
        if sb3_train is not None:
            times["sb3"].append(min(sb3_train() for _ in range(args.inner)))
            line += f", sb3 train {times['sb3'][-1]:.4f}"
        print(f"round {r + 1} (s per batch): {line}; all forms identical to before", flush=True)
    med = {k: statistics.median(v) for k, v in times.items() if v}
    summary = {
        "median_s": med,
        "per_round_s": {k: v for k, v in times.items() if v},
        "before_over_form_median_round": {
            f: statistics.median([b / a for a, b in zip(times[f], times["before"], strict=True)])
            for f in FORMS[1:]
        },
        "s12_over_after_median_round": statistics.median(
            [b / a for a, b in zip(times["after"], times["s12"], strict=True)]
        ),
        "ms_per_update_step": {k: 1e3 * v / cfg.updates_per_batch for k, v in med.items()},
        "frames": args.frames,
        "clock": args.clock,
        "load": os.getloadavg(),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parents[1],
        ).stdout.strip()
        or None,
    }
    if "sb3" in med:
        summary["over_sb3"] = {f: med[f] / med["sb3"] for f in FORMS}
    print(json.dumps(summary, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
