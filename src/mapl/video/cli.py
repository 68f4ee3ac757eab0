"""``mapl render``: an offscreen MP4 of a run's policy walking, with the command and measured velocity shown."""

from __future__ import annotations

import argparse
from pathlib import Path

from mapl.arg_types import positive_int
from mapl.help_format import DefaultsHelpFormatter


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a run's policy offscreen to an MP4 (tracking camera, command overlay)",
        description=(
            "Roll out a run's latest (or a given) checkpoint on one robot of the run's terrain, pushes off, and "
            "write an H.264 MP4 seen from a camera following the base, with the command and the measured base "
            "velocity (0.2 s mean) drawn on every frame. Headless: MUJOCO_GL=egl (the default when unset) or "
            "osmesa; needs the system's EGL (Debian: libegl1 libgl1-mesa-dri) or OSMesa (libosmesa6)."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("run_dir", type=Path, help="run folder (or a checkpoint file inside one)")
    p.add_argument("--out", type=Path, default=None, help="MP4 output (default: RUN_DIR/walk.mp4)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint file (default: the run's latest)")
    p.add_argument("--seconds", type=float, default=10.0, help="video length (simulated seconds)")
    p.add_argument("--fps", type=positive_int, default=50, help="frame rate: the policy rate (50 Hz) or its divisor")
    p.add_argument("--width", type=int, default=640, help="frame width in pixels (even)")
    p.add_argument("--height", type=int, default=480, help="frame height in pixels (even)")
    p.add_argument("--msaa", type=int, default=0, help="multisample anti-aliasing (4 is cheap on a GPU, slow on CPU)")
    p.add_argument(
        "--command",
        default=None,
        metavar="VX,VY,YAW",
        help="fixed command: forward and lateral velocity (m/s), yaw rate (rad/s); write --command=-0.5,0,0 "
        "for a negative first value (default: the env's random commands)",
    )
    p.add_argument("--terrain-level", type=int, default=None, help="difficulty row on uneven terrains (0 = easiest)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--distance", type=float, default=2.2, help="camera distance to the base (m)")
    p.add_argument("--azimuth", type=float, default=135.0, help="camera azimuth (degrees, world frame)")
    p.add_argument("--elevation", type=float, default=-20.0, help="camera elevation (degrees)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_render)


def run_render(args: argparse.Namespace) -> int:
    from mapl.video.render import CameraSettings, VideoSettings, parse_command, render_run

    command = parse_command(args.command) if args.command is not None else None
    settings = VideoSettings(
        seconds=args.seconds,
        fps=args.fps,
        width=args.width,
        height=args.height,
        msaa=args.msaa,
        camera=CameraSettings(distance=args.distance, azimuth=args.azimuth, elevation=args.elevation),
        progress=not args.no_progress,
    )
    result = render_run(
        args.run_dir,
        args.out,
        settings,
        checkpoint=args.checkpoint,
        command=command,
        terrain_level=args.terrain_level,
        seed=args.seed,
    )
    print(
        f"{result.frames} frames ({result.steps} policy steps, {args.width}x{args.height} at {args.fps} fps) in "
        f"{result.wall_s:.1f} s: {result.frames_per_s:.1f} frames/s ({result.render_s:.1f} s drawing)"
    )
    print(f"written to {result.path}")
    return 0
