# The paper's main result at CPU scale (docs/training.md, "Uneven terrain on two cores"): every method on the
# four terrains with the CPU preset (1024 envs, 128x3 nets; blind off the plane), each with its shipped
# defaults: 400 PPO iterations (9.83 M env steps) on the plane, 800 (19.7 M) on the uneven terrains, where the
# curriculum needs the extra time (one row per 20 s episode at most). About 40 min per 400 iterations with two runs side by side on 2 cores (one thread each).
# Offline: the rule teacher stands in for the LLM and LLM Reward uses the hand-written example function, so
# these are learning results of the pipeline, not LLM results.
#   mapl sweep cpu --jobs 2 --threads 1 && mapl report runs/cpu
name: cpu
runs_dir: runs/cpu
iterations: 400
method_args:
  llm-reward: [--reward-code, "{examples}/reward_code_example.py"]
eval: {num_envs: 64, steps: 500, commands: [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0], posture_envs: 16,
       posture_samples: 20, levels: [0, 3, 6, 9], level_seconds: 20}
experiments:
  plane:  # Fig. 3, Fig. 5, Fig. 7 and the final-tracking table on the plane
    methods: [expert, mapl]
    terrains: [plane]
    seeds: [0, 1, 2]
  rough:  # the same on the uneven terrains, plus the terrain-level curves and the fixed-level table
    methods: [expert, mapl]
    terrains: [waves, stairs, obstacles]
    seeds: [0, 1, 2]
    iterations: 800
  baselines:  # LAPP (no environment reward) and LLM Reward, one seed each
    methods: [lapp, llm-reward]
    terrains: [plane]
    seeds: [0]
  baselines-rough:
    methods: [lapp, llm-reward]
    terrains: [waves, stairs, obstacles]
    seeds: [0]
    iterations: 800
