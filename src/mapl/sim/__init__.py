"""The Go2 simulation: model, terrains, the batched env."""

import os

# torch's OpenMP workers otherwise spin after every parallel op; on two shared cores a spinning worker
# whose partner was preempted burns the core the partner needs (PPO updates 5-10x slower beside one busy
# process, docs/benchmarks.md). Read once when torch loads, so it is set here, before any torch import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
