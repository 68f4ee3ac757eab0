# The paper's full experiment grid (Sec. V): 4 terrains x 4 methods x 5 seeds, every ablation with 3 seeds.
# Sized for GPUs or a cluster, not a laptop: 4096 envs per run (--preset paper), 1500 PPO iterations (the
# paper does not state its iteration count; 1500 is Legged Gym's Go2 default), GPT-5-mini as the teacher.
# Needs an endpoint: export MAPL_LLM_BASE_URL=https://api.openai.com/v1 and OPENAI_API_KEY (or any
# OpenAI-compatible server). Every LLM answer is cached in each run's labels.sqlite; rerunning costs nothing.
#   mapl sweep paper --threads 4 --ray-address auto && mapl report runs/paper
name: paper
runs_dir: runs/paper
iterations: 1500
common: [--preset, paper, --teacher, llm, --llm-model, gpt-5-mini]
eval: {num_envs: 64, steps: 500, commands: [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0], posture_envs: 16, posture_samples: 20}
jobs:
  accuracy: {command: [accuracy, --pairs, "100", --teacher, llm, --llm-model, gpt-5-mini], creates: accuracy.json}
experiments:
  main:
    methods: [expert, mapl, lapp, llm-reward]
    terrains: [plane, waves, stairs, obstacles]
    seeds: [0, 1, 2, 3, 4]
  ablation:  # "the same 2000 trajectory pairs" for the objective subsets
    methods: [mapl]
    terrains: [plane]
    seeds: [0, 1, 2]
    variants:
      - {name: vel, args: [--objectives, velocity, --initial-pairs, "2000"]}
      - {name: sta, args: [--objectives, stability, --initial-pairs, "2000"]}
      - {name: smo, args: [--objectives, smoothness, --initial-pairs, "2000"]}
      - {name: vel-sta, args: [--objectives, "velocity,stability", --initial-pairs, "2000"]}
      - {name: vel-smo, args: [--objectives, "velocity,smoothness", --initial-pairs, "2000"]}
      - {name: sta-smo, args: [--objectives, "stability,smoothness", --initial-pairs, "2000"]}
      - {name: all-2000, args: [--initial-pairs, "2000"]}
      # the paper compares LLM backbones without naming them all: put the models you want to compare here
      - {name: llm-gpt-5-nano, args: [--llm-model, gpt-5-nano]}
      - {name: llm-gpt-4.1-mini, args: [--llm-model, gpt-4.1-mini]}
      - {name: buffer-500, args: [--buffer-size, "500"]}
      - {name: votes-1, args: [--votes, "1"]}
      - {name: votes-5, args: [--votes, "5"]}
  potential:
    terrains: [plane, waves, stairs, obstacles]
    methods: [mapl, lapp, llm-reward]
    seeds: [0, 1, 2, 3, 4]
    variants:
      - {name: score, methods: [mapl], args: [--reward-mode, score]}  # MAPL's default is the potential difference
      - {name: potential, methods: [lapp, llm-reward], args: [--reward-mode, potential]}
  lambda:
    methods: [mapl]
    terrains: [plane]
    seeds: [0, 1, 2]
    variants:
      - {name: lam-vel-0.5, args: [--lambdas, "velocity=0.5,stability=1,smoothness=0.1"]}
      - {name: lam-vel-3, args: [--lambdas, "velocity=3,stability=1,smoothness=0.1"]}
      - {name: lam-sta-0.3, args: [--lambdas, "velocity=1.5,stability=0.3,smoothness=0.1"]}
      - {name: lam-sta-3, args: [--lambdas, "velocity=1.5,stability=3,smoothness=0.1"]}
      - {name: lam-smo-0.5, args: [--lambdas, "velocity=1.5,stability=1,smoothness=0.5"]}
      - {name: lam-smo-1, args: [--lambdas, "velocity=1.5,stability=1,smoothness=1"]}
