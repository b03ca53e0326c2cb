"""The ``handmocap`` command line.

Commands arrive with the issues that build them; today: ``handmocap hand-model [PATH]`` loads the
bundled open hand model (or a ``.npz``/MANO ``.pkl`` the user names) and prints what it holds.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

import numpy as np

from .core.hand_model import HandModel, HandModelError, default_hand_model
from .core.kinematics import bone_vectors, reference_length
from .core.mano_pickle import ManoPickleError
from .core.skeleton import BONES, JOINT_NAMES, PARENTS

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handmocap",
        description="Monocular hand motion capture (DetNet → IKNet) for Blender.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    hand = commands.add_parser("hand-model", help="describe a hand model (default: the bundled open hand)")
    hand.add_argument("path", nargs="?", help="a hand_model .npz or an official MANO_RIGHT.pkl/MANO_LEFT.pkl")
    hand.set_defaults(handler=_describe_hand_model)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``handmocap`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return args.handler(args)
    except (HandModelError, ManoPickleError, FileNotFoundError) as error:
        log.error("%s", error)
        return 1


def _describe_hand_model(args: argparse.Namespace) -> int:
    model = HandModel.load(args.path) if args.path else default_hand_model()
    lengths_mm = 1000.0 * np.linalg.norm(bone_vectors(model.joint_template), axis=-1)
    unit_betas = 2.0 * np.eye(model.num_betas)
    reference_range_mm = 1000.0 * reference_length(model.rest_joints(np.concatenate((unit_betas, -unit_betas))))
    lines = [
        f"hand model: {model.source}",
        f"  hand: {model.hand}; vertices: {len(model.vertices)}; faces: {len(model.faces)}; β: {model.num_betas}",
        f"  wrist → middle MCP at β = 0: {1000.0 * reference_length(model.joint_template):.1f} mm "
        f"(β = ±2 on one direction: {reference_range_mm.min():.1f}–{reference_range_mm.max():.1f} mm)",
        "  bone lengths at β = 0 (mm):",
        *(f"    {JOINT_NAMES[PARENTS[b]]:>11} → {JOINT_NAMES[b]:<11} {lengths_mm[b]:6.1f}" for b in BONES),
    ]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
