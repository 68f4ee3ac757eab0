"""Seconds per pair-view clip (``mapl ui``) and bytes of joint states per stored trajectory.

    python benchmarks/bench_clips.py RUN_DIR --clips 8

RUN_DIR is any run folder with a ``trajectories.npz`` and ``config.yaml`` (e.g. a 1-iteration ``mapl train``).
Each clip is one trajectory's 30 joint states drawn offscreen at 320x240 on the run's scene and encoded to MP4,
as the server does on a clip's first request; the first clip (GL context and terrain window set-up) is timed
apart from the median of the rest.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from mapl.training import run_dir as rd
from mapl.trajectories.buffer import RUN_TRAJECTORY_FILE, TrajectoryBuffer
from mapl.video.replay import TrajectoryClips, run_terrain


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--clips", type=int, default=8)
    args = parser.parse_args()
    batch = TrajectoryBuffer.load(args.run_dir / RUN_TRAJECTORY_FILE).all()
    if batch.qpos is None:
        raise SystemExit(f"{args.run_dir} was recorded without joint states")
    config = rd.load_config(args.run_dir)
    start = time.perf_counter()
    clips = TrajectoryClips(run_terrain(config))
    setup = time.perf_counter() - start
    times, sizes = [], []
    try:
        for qpos in batch.qpos[: args.clips]:
            t0 = time.perf_counter()
            sizes.append(len(clips.mp4(qpos, 25.0)))
            times.append(time.perf_counter() - t0)
    finally:
        clips.close()
    result = {
        "terrain": config.env.terrain,
        "first_clip_s": round(times[0], 3),
        "setup_s": round(setup, 3),
        "median_clip_s": round(statistics.median(times[1:] or times), 3),
        "mean_mp4_bytes": round(statistics.mean(sizes)),
        "qpos_bytes_per_trajectory": int(batch.qpos[0].nbytes),
        "frames_per_clip": int(batch.qpos.shape[1]),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
