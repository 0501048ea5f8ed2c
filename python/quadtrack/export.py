"""`python -m quadtrack.export CHECKPOINT OUT.onnx`: a trained policy as an ONNX graph, its
observation normalisation inside, from the checkpoint's `policy.safetensors` (which
`quadtrack export --checkpoint CHECKPOINT` writes). The graph's inputs and outputs are those of
`quadtrack.policy`'s docstring."""

from __future__ import annotations

import argparse
import sys

from .policy import OPSET, Policy


def main(argv: list[str] | None = None) -> int:
    """Parses the command line, writes the graph and checks it on the export's probe."""
    parser = argparse.ArgumentParser(prog="python -m quadtrack.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a checkpoint directory with policy.safetensors, or such a file")
    parser.add_argument("out", help="the .onnx file to write")
    args = parser.parse_args(argv)
    try:
        policy = Policy.load(args.checkpoint)
        gap = policy.probe_gap()
        policy.export_onnx(args.out)
    except (OSError, ValueError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    inputs = ", ".join(i.name for i in policy.graph.graph.input)
    print(f"wrote {args.out}: the {policy.stage}, inputs {inputs}, output action_mean, opset {OPSET}; "
          f"largest gap to the Rust policy on the probe {gap:.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
