"""Why a potential-difference reward needs a critic that can reproduce Phi: measured on a MAPL run's policy.

    python benchmarks/bench_potential_mechanism.py RUN_DIR [--envs 256 --steps 400 --threads 1]

Rolls out the run's policy (deterministic, pushes off) with its last scorer and records, per env step, the
critic's observations, the scorer's inputs and Phi = sigma(s). Reports:

- how well the critic's own inputs explain Phi: R^2 of a linear fit and of an MLP the critic's size (128 x 3,
  ELU), fitted on half the envs and scored on the other half; the same with the scorer's inputs added (what a
  privileged critic sees);
- Phi's lag-1 autocorrelation within episodes, and the spread of Phi against the spread of its per-step
  difference (the potential reward) and of (1 - gamma) Phi (the part of that reward that is not shaping).

Prints one JSON object; docs/benchmarks.md quotes it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from run_rollout import rebuild, rollout_arguments


def roll_out(run: Path, envs: int, steps: int, seed: int, threads: int) -> dict[str, np.ndarray]:
    env, reward, policy = rebuild(run, envs, seed, threads)
    obs = env.get_observations()
    critic, states, phi, fresh = [], [], [], []
    for _ in range(steps):
        critic.append(obs["critic"].numpy().copy())  # what the critic sees before the step
        obs, _, _, _ = env.step(policy(obs))
        phi.append(reward(env).copy())  # Phi of the state reached (the record is written before any reset)
        states.append(reward.last_states.copy())
        fresh.append(env.state_record["episode_step"] == 1)
    # pair each Phi(s_{t+1}) with the critic observation of s_{t+1}: the observation after step t
    return {
        "critic": np.stack(critic[1:]),
        "states": np.stack(states[:-1]),
        "phi": np.stack(phi[:-1]),
        "fresh": np.stack(fresh[:-1]),
        "done_next": np.stack(fresh[1:]),
    }


def r2(pred: np.ndarray, target: np.ndarray) -> float:
    return float(1.0 - np.mean((pred - target) ** 2) / np.var(target))


def fit_linear(x_tr, y_tr, x_te, y_te) -> float:
    a = np.hstack([x_tr, np.ones((len(x_tr), 1))])
    w, *_ = np.linalg.lstsq(a, y_tr, rcond=None)
    return r2(np.hstack([x_te, np.ones((len(x_te), 1))]) @ w, y_te)


def fit_mlp(x_tr, y_tr, x_te, y_te, iters: int = 3000, seed: int = 0) -> float:
    torch.manual_seed(seed)
    mean, std = x_tr.mean(0), x_tr.std(0) + 1e-6
    xt = torch.as_tensor((x_tr - mean) / std, dtype=torch.float32)
    yt = torch.as_tensor(y_tr, dtype=torch.float32)
    layers, width = [], xt.shape[1]
    for _ in range(3):
        layers += [torch.nn.Linear(width, 128), torch.nn.ELU()]
        width = 128
    net = torch.nn.Sequential(*layers, torch.nn.Linear(width, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(iters):
        idx = torch.randint(0, len(xt), (4096,), generator=gen)
        loss = torch.nn.functional.mse_loss(net(xt[idx]).squeeze(1), yt[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = net(torch.as_tensor((x_te - mean) / std, dtype=torch.float32)).squeeze(1).numpy()
    return r2(pred, y_te)


def analyse(data: dict[str, np.ndarray], gamma: float = 0.99) -> dict[str, float]:
    steps, envs = data["phi"].shape
    valid = ~data["done_next"]  # drop rows whose critic observation is a reset state, not the scored one
    half = np.arange(envs) < envs // 2
    tr, te = valid & half[None, :], valid & ~half[None, :]
    critic, both = data["critic"], np.concatenate([data["critic"], data["states"]], axis=2)
    phi = data["phi"]
    out = {"samples": int(valid.sum())}
    for name, x in (("critic_obs", critic), ("critic_obs_plus_scorer_inputs", both)):
        out[f"r2_linear_{name}"] = fit_linear(x[tr], phi[tr], x[te], phi[te])
        out[f"r2_mlp_{name}"] = fit_mlp(x[tr], phi[tr], x[te], phi[te])
    same_episode = ~data["fresh"][1:]  # phi[t] and phi[t+1] in one episode
    a, b = phi[:-1][same_episode], phi[1:][same_episode]
    diff = b - a
    out["phi_lag1_autocorrelation"] = float(np.corrcoef(a, b)[0, 1])
    out["phi_std"] = float(phi.std())
    out["phi_difference_std"] = float(diff.std())
    out["one_minus_gamma_phi_std"] = float((1 - gamma) * phi.std())
    return out


def main() -> None:
    args = rollout_arguments(__doc__, envs=256, steps=400).parse_args()
    data = roll_out(args.run_dir, args.envs, args.steps, args.seed, args.threads)
    result = {"run_dir": str(args.run_dir), "envs": args.envs, "steps": args.steps, **analyse(data)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
