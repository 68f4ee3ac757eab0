# The paper's grid in the same shape, tiny, for a 2-core laptop: every method, terrain, ablation and figure.
# Offline: the rule teacher stands in for the LLM and LLM Reward uses the hand-written example function
# (examples/reward_code_example.py). Its numbers check the pipeline; they are not learning results.
#   mapl sweep smoke && mapl report runs/smoke
name: smoke
runs_dir: runs/smoke
iterations: 16
common: [--num-envs, "64", --set, train.num_steps_per_env=16, --set, "train.actor.hidden_dims=[64,64]",
         --set, "train.critic.hidden_dims=[64,64]"]
method_args:
  mapl: &prefs [--update-every, "6", --initial-pairs, "100", --pairs-per-update, "50", --buffer-size, "256",
                --set, mapl.initial_trajectories=128, --set, mapl.max_training_pairs=200,
                --set, "mapl.scorer={embed_dim: 32, num_heads: 2, ff_dim: 64}", --set, mapl.scorer_train.epochs=8]
  lapp: *prefs
  llm-reward: [--reward-code, "{examples}/reward_code_example.py"]
eval: {num_envs: 16, steps: 100, commands: [0.4, 0.7, 1.0], posture_envs: 16, posture_samples: 20}
jobs:
  accuracy: {command: [accuracy, --pairs, "40"], creates: accuracy.json}
experiments:
  main:  # Fig. 3 (training curves), Fig. 5 (velocity error), Fig. 7 (posture), the final-tracking table
    methods: [expert, mapl, lapp, llm-reward]
    terrains: [plane, waves, stairs, obstacles]
    seeds: [0, 1]
  ablation:  # Fig. 4: objective subsets, teacher quality (the LLM-backbone panel), buffer size, votes per ranking
    methods: [mapl]
    terrains: [plane]
    seeds: [0]
    variants:
      - {name: vel, args: [--objectives, velocity]}
      - {name: sta, args: [--objectives, stability]}
      - {name: smo, args: [--objectives, smoothness]}
      - {name: vel-sta, args: [--objectives, "velocity,stability"]}
      - {name: vel-smo, args: [--objectives, "velocity,smoothness"]}
      - {name: sta-smo, args: [--objectives, "stability,smoothness"]}
      - {name: teacher-exact, args: [--rule-error-rate, all=0]}
      - {name: teacher-noisy, args: [--rule-error-rate, all=0.4]}
      - {name: buffer-128, args: [--buffer-size, "128"]}
      - {name: votes-1, args: [--votes, "1"]}
      - {name: votes-5, args: [--votes, "5"]}
  potential:  # Fig. 6: each method with and without the potential difference (the base runs are in main)
    terrains: [plane, waves, stairs, obstacles]
    methods: [mapl, lapp, llm-reward]
    seeds: [0]
    variants:
      - {name: score, methods: [mapl], args: [--reward-mode, score]}  # MAPL's default is the potential difference
      - {name: potential, methods: [lapp, llm-reward], args: [--reward-mode, potential]}
  lambda:  # Fig. 8: one lambda changed at a time from the plane preset (1.5, 1, 0.1)
    methods: [mapl]
    terrains: [plane]
    seeds: [0]
    variants:
      - {name: lam-vel-0.5, args: [--lambdas, "velocity=0.5,stability=1,smoothness=0.1"]}
      - {name: lam-vel-3, args: [--lambdas, "velocity=3,stability=1,smoothness=0.1"]}
      - {name: lam-sta-0.3, args: [--lambdas, "velocity=1.5,stability=0.3,smoothness=0.1"]}
      - {name: lam-sta-3, args: [--lambdas, "velocity=1.5,stability=3,smoothness=0.1"]}
      - {name: lam-smo-0.5, args: [--lambdas, "velocity=1.5,stability=1,smoothness=0.5"]}
      - {name: lam-smo-1, args: [--lambdas, "velocity=1.5,stability=1,smoothness=1"]}
