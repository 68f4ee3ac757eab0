"""``mapl export``: a run's policy as ONNX and TorchScript, with its observation and action spec as JSON."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="export a run's policy for deployment: ONNX, TorchScript and a JSON spec",
        description=(
            "Write the deterministic policy of a run's latest (or a given) checkpoint as policy.onnx (input 'obs' "
            "of shape (batch, obs_dim), output 'actions') and policy.pt (TorchScript), both including RSL-RL's "
            "observation normaliser, plus policy_spec.json: observation terms with slices, units, scales and "
            "clipping, the height-scan layout, joint order, default angles, action scale, PD gains, torque "
            "limits and control rate. The exports are checked against the PyTorch policy."
        ),
    )
    p.add_argument("run_dir", type=Path, help="run folder (or a checkpoint file inside one)")
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="checkpoint file, e.g. RUN/model_300.pt (default: RUN/checkpoints/latest.pt)",
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (default: RUN_DIR/export)")
    p.add_argument("--opset", type=int, default=None, help="ONNX opset, 18 or newer (default: 18)")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from mapl.export.policy_export import export_policy

    result = export_policy(args.run_dir, out=args.out, checkpoint=args.checkpoint, opset=args.opset)
    onnx_check = (
        "onnxruntime not installed, graph checked only"
        if result.onnx_max_abs_diff is None
        else f"onnxruntime vs PyTorch max |diff| {result.onnx_max_abs_diff:.2g}"
    )
    print(
        f"exported {result.checkpoint} (iteration {result.iteration}): {result.obs_dim} observations -> "
        f"{result.num_actions} joint actions at {result.control_rate_hz:g} Hz"
    )
    print(f"  ONNX         {result.onnx}  ({onnx_check})")
    print(f"  TorchScript  {result.torchscript}  (max |diff| {result.torchscript_max_abs_diff:.2g})")
    print(f"  spec         {result.spec}")
    return 0
