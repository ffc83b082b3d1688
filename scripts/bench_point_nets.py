"""The point-cloud networks side by side (issue 9): ModelNet10 test accuracy, parameters, CPU
inference time per cloud, and training time, from trained weights files.

    .venv/bin/python scripts/bench_point_nets.py --data ../shared/data/modelnet10 \
        knnnet.pt pointnet.pt deepsets.pt

Accuracy is recomputed on the test split (not read from the record); inference is the
median over ``--runs`` single clouds, one torch thread and the default threads; the training
CPU seconds (all threads) and epochs come from each file's record (``foldcell train`` wrote
them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.training_cli import inference_ms, load_split
from domain.perception.network_weights import load_weights
from domain.perception.pretraining import predict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("weights", type=Path, nargs="+")
    parser.add_argument("--data", type=Path, default=Path("../shared/data/modelnet10"))
    parser.add_argument("--runs", type=int, default=100)
    args = parser.parse_args()
    test = load_split(args.data, "test")
    table = Table(title=f"ModelNet10 test ({len(test.labels)} clouds), this machine's CPU")
    for col in ("network", "test accuracy", "parameters", "ms / cloud (1 thread)",
                f"ms / cloud ({torch.get_num_threads()} threads)", "epochs",
                "training CPU s", "CPU s / epoch"):
        table.add_column(col, justify="left" if col == "network" else "right")
    threads = torch.get_num_threads()
    for path in args.weights:
        net, record = load_weights(path)
        accuracy = float((predict(net, test.clouds) == test.labels).mean())
        torch.set_num_threads(1)
        one = inference_ms(net, test.clouds, args.runs)
        torch.set_num_threads(threads)
        many = inference_ms(net, test.clouds, args.runs)
        epochs = int(record.get("epochs", 0))
        seconds = float(record.get("train_cpu_seconds", record.get("train_seconds", 0.0)))
        table.add_row(record["network"], f"{accuracy:.1%}",
                      f"{sum(p.numel() for p in net.parameters()):,}", f"{one:.1f}",
                      f"{many:.1f}", str(epochs), f"{seconds:.0f}",
                      f"{seconds / max(epochs, 1):.0f}")
    Console(width=150).print(table)


if __name__ == "__main__":
    main()
