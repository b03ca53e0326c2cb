"""Parameters, FLOPs and CPU latency of both DetNet variants on 128×128 crops.

    .venv/bin/python benchmarks/detnet_flops.py [--threads 2] [--repeats 5] [--variants lite paper]

FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` for one crop through ``DetNet`` (the
maps; the read-out adds no matrix work). It counts convolutions and matrix products only, at 2 FLOPs per
multiply-accumulate (FLOPs = 2 × MACs); batch norm, activations, concatenation and upsampling are not
counted. Latency is the median wall time per crop of ``DetNetInference`` (maps + read-out) in eval mode
under ``torch.inference_mode``, at batch 1 and 8, in float32 and under bfloat16 autocast, with
``--threads`` intra-op threads, after one warm-up call.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from training.models.detnet import CROP_SIZE, VARIANTS, DetNet, DetNetConfig, DetNetInference


def count_flops(model: torch.nn.Module) -> int:
    """FLOPs (2 × MACs of convolutions and matrix products) of one 128×128 crop."""
    counter = FlopCounterMode(display=False)
    with counter, torch.inference_mode():
        model(torch.zeros(1, CROP_SIZE, CROP_SIZE, 3, dtype=torch.uint8))
    return counter.get_total_flops()


def latency_ms(model: torch.nn.Module, batch: int, bf16: bool, repeats: int) -> float:
    """Median milliseconds per crop over ``repeats`` calls on a batch of random uint8 crops."""
    images = torch.randint(0, 256, (batch, CROP_SIZE, CROP_SIZE, 3), dtype=torch.uint8)
    times = []
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        model(images)
        for _ in range(repeats):
            started = time.perf_counter()
            model(images)
            times.append(time.perf_counter() - started)
    return 1000.0 * statistics.median(times) / batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=["lite", "paper"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, median of {args.repeats}; FLOPs = 2 x MACs")
    columns = " ".join(f"{f'b{batch} {kind}':>8}" for batch in (1, 8) for kind in ("fp32", "bf16"))
    print(f"{'variant':8} {'params':>8} {'GFLOPs':>7}   ms/crop: {columns}")
    for variant in args.variants:
        torch.manual_seed(0)
        detnet = DetNet(DetNetConfig(variant)).eval()
        parameters = sum(p.numel() for p in detnet.parameters())
        flops = count_flops(detnet)
        model = DetNetInference(detnet).eval()
        timings = [latency_ms(model, batch, bf16, args.repeats) for batch in (1, 8) for bf16 in (False, True)]
        cells = " ".join(f"{value:8.1f}" for value in timings)
        print(f"{variant:8} {parameters / 1e6:7.2f}M {flops / 1e9:7.2f}            {cells}")


if __name__ == "__main__":
    main()
