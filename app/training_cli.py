"""``foldcell train NETWORK`` and ``foldcell eval modelnet``: pretraining the point-cloud networks
on ModelNet10 (thesis §6.6, issue 9) and testing them.

    foldcell train knnnet --data ../shared/data/modelnet10 --out knnnet.pt --epochs 40
    foldcell eval modelnet --data ../shared/data/modelnet10 [--weights knnnet.pt] [--json]

Training writes a checkpoint (``OUT`` with ``.ckpt``) after every epoch; ``--resume`` goes on
from it, so a run cut off loses at most one epoch. At the end it writes the weights and their
record (``OUT`` with ``.json``: the command, the seed, the epochs, the seconds, the test
accuracy, the SHA-256).
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from app.perception_cli import eval_cli

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

train_cli = typer.Typer(help="Pretrain the point-cloud networks (thesis §6.6).",
                        no_args_is_help=True)

DataOpt = Annotated[Path, typer.Option(help="The folder of modelnet10_train.npz and "
                                       "modelnet10_test.npz.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")]


@dataclass(frozen=True)
class PointSet:
    """One split of ModelNet10: clouds centred in the unit ball (M, 1024, 3), labels (M,)."""

    clouds: npt.NDArray[np.float32]
    labels: npt.NDArray[np.int64]
    classes: list[str]


def load_split(data: Path, split: str) -> PointSet:
    """``modelnet10_<split>.npz`` of ``data``, normalised (thesis §6.1); ``InvalidInput`` for a
    missing or malformed file."""
    from domain.errors import InvalidInput
    from domain.perception.pretraining import normalise

    path = data / f"modelnet10_{split}.npz"
    try:
        with np.load(path, allow_pickle=False) as f:
            points, labels, classes = f["points"], f["labels"], f["classes"]
    except (OSError, KeyError, ValueError) as exc:
        raise InvalidInput(f"cannot read {path} (points, labels, classes): {exc}") from exc
    if points.ndim != 3 or points.shape[2] != 3 or len(points) != len(labels):
        raise InvalidInput(f"{path}: points must be (M, n, 3) with M labels, got "
                           f"{points.shape} and {labels.shape}")
    if labels.min() < 0 or labels.max() >= len(classes):
        raise InvalidInput(f"{path}: labels outside 0..{len(classes) - 1}")
    try:
        clouds = normalise(points)
    except ValueError as exc:
        raise InvalidInput(f"{path}: {exc}") from exc
    return PointSet(clouds, labels.astype(np.int64), [str(c) for c in classes])


def _fail(exc: Exception) -> typer.Exit:
    from domain.errors import FoldcellError

    if isinstance(exc, FoldcellError):
        err_console.print(Text.assemble((exc.code, "bold red"), " ", exc.message))
        return typer.Exit(1)
    raise exc


def train_network(
    network: str,
    data: Path,
    out: Path,
    epochs: int,
    budget_s: float | None,
    seed: int,
    resume: bool,
) -> dict[str, Any]:
    """Train ``network`` on the train split until ``epochs`` or ``budget_s`` CPU seconds of
    training, test it on the test split, and save it; its record."""
    import torch
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from domain.errors import InvalidInput
    from domain.perception.network_weights import save_weights
    from domain.perception.pretraining import NETWORKS, Trainer, TrainingConfig, predict

    if network not in NETWORKS:
        raise InvalidInput(f"no network {network!r}: {', '.join(NETWORKS)}")
    train, test = load_split(data, "train"), load_split(data, "test")
    torch.manual_seed(seed)
    net = NETWORKS[network](len(train.classes))
    started = time.perf_counter()
    err_console.print(f"{network}: {len(train.labels)} training clouds, {len(test.labels)} "
                      "test clouds" + (" · K of every training cloud, once" if network ==
                                       "knnnet" else ""), highlight=False)
    trainer = Trainer(net, TrainingConfig(seed=seed), train.clouds, train.labels)
    checkpoint = out.with_suffix(".ckpt")
    if resume and checkpoint.exists():
        trainer.load_state_dict(torch.load(checkpoint, weights_only=False))
        err_console.print(f"resumed from {checkpoint} after epoch {trainer.epoch}",
                          highlight=False)
    err_console.print(f"ready in {time.perf_counter() - started:.0f} s", highlight=False)
    history: list[dict[str, Any]] = []
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[status]}"), console=err_console,
                  transient=False) as bar:
        task = bar.add_task(f"{network} epoch {trainer.epoch + 1}", total=1, status="")
        while trainer.epoch < epochs and (budget_s is None or trainer.cpu_seconds < budget_s):
            bar.update(task, description=f"{network} epoch {trainer.epoch + 1}/{epochs}",
                       completed=0)
            report = trainer.run_epoch(
                on_batch=lambda done, total: bar.update(task, completed=done, total=total))
            history.append({"epoch": report.epoch, "loss": round(report.loss, 4),
                            "train_accuracy": round(report.train_accuracy, 4),
                            "seconds": round(report.seconds, 1),
                            "cpu_seconds": round(report.cpu_seconds, 1),
                            "learning_rate": report.learning_rate})
            bar.update(task, status=f"loss {report.loss:.3f} · train {report.train_accuracy:.1%}"
                       f" · {report.seconds:.0f} s")
            torch.save(trainer.state_dict(), checkpoint)
            if not err_console.is_terminal:  # a log file gets a line per epoch instead
                err_console.print(f"epoch {report.epoch}: loss {report.loss:.4f}, train "
                                  f"{report.train_accuracy:.1%}, {report.seconds:.0f} s "
                                  f"({report.cpu_seconds:.0f} CPU s), "
                                  f"lr {report.learning_rate:g}", highlight=False)
    predicted = predict(trainer.net, test.clouds)
    accuracy = float((predicted == test.labels).mean())
    per_class = {c: float((predicted[test.labels == i] == i).mean())
                 for i, c in enumerate(test.classes)}
    record = {
        "command": "foldcell train " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
        "seed": seed, "epochs": trainer.epoch, "train_seconds": round(trainer.seconds, 1),
        "train_cpu_seconds": round(trainer.cpu_seconds, 1),
        "config": trainer.config.as_dict(), "classes_names": train.classes,
        "test_accuracy": round(accuracy, 4),
        "test_accuracy_per_class": {c: round(a, 4) for c, a in per_class.items()},
        "parameters": sum(p.numel() for p in trainer.net.parameters()),
        "inference_ms_per_cloud": round(inference_ms(trainer.net, test.clouds), 2),
        "trained_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "torch": torch.__version__, "threads": torch.get_num_threads(),
        "history": history,
    }
    return save_weights(trainer.net, out, record)


def inference_ms(net: Any, clouds: npt.NDArray[np.float32], runs: int = 50) -> float:
    """Median wall time (ms) to classify one cloud, the network in evaluation mode."""
    import torch

    net.eval()
    times = []
    with torch.no_grad():
        for i in range(runs + 5):
            one = torch.from_numpy(clouds[i % len(clouds)][None])
            t0 = time.perf_counter()
            net(one)
            times.append(time.perf_counter() - t0)
    return float(np.median(times[5:]) * 1000)


def _command_for(network: str) -> Any:
    def command(
        data: DataOpt,
        out: Annotated[Path, typer.Option(help="The weights file to write (.pt; its record "
                                          "goes beside it as .json).")],
        epochs: Annotated[int, typer.Option(help="Epochs to train (the thesis: 100).")] = 40,
        budget_s: Annotated[float | None, typer.Option(
            "--budget-s", help="Stop after the epoch that passes this many CPU seconds of "
            "training (all threads).")] = None,
        seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 0,
        resume: Annotated[bool, typer.Option(help="Go on from OUT.ckpt if it exists.")]
        = False,
        threads: Annotated[int | None, typer.Option(help="torch CPU threads.")] = None,
    ) -> None:
        import torch

        if threads is not None:
            torch.set_num_threads(threads)
        try:
            record = train_network(network, data, out, epochs, budget_s, seed, resume)
        except Exception as exc:
            raise _fail(exc) from None
        console.print(f"{network}: {record['epochs']} epochs in {record['train_seconds']:.0f} s"
                      f", test accuracy {record['test_accuracy']:.1%}, "
                      f"{record['inference_ms_per_cloud']:.1f} ms per cloud · {out}",
                      highlight=False)

    command.__name__ = f"train_{network}"
    return command


NETWORK_NAMES = ("knnnet", "pointnet", "deepsets")
"""``domain.perception.pretraining.NETWORKS``'s keys, named here so that the CLI starts
without importing torch."""
for _name in NETWORK_NAMES:
    train_cli.command(_name, help=f"Train {_name} on ModelNet10 (thesis §6.6).")(
        _command_for(_name))


@eval_cli.command("modelnet")
def eval_modelnet(
    data: DataOpt,
    weights: Annotated[Path | None, typer.Option(
        help="Weights file (default: the shipped KnnNet).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Test the network on the ModelNet10 test split: accuracy per class and overall."""
    from domain.perception.network_weights import load_weights, shipped_knnnet
    from domain.perception.pretraining import predict

    try:
        net, record = load_weights(weights) if weights is not None else shipped_knnnet()
        test = load_split(data, "test")
    except Exception as exc:
        raise _fail(exc) from None
    t0 = time.perf_counter()
    predicted = predict(net, test.clouds)
    seconds = time.perf_counter() - t0
    per_class = {c: {"correct": int((predicted[test.labels == i] == i).sum()),
                     "total": int((test.labels == i).sum())}
                 for i, c in enumerate(test.classes)}
    accuracy = float((predicted == test.labels).mean())
    if as_json:
        print(json.dumps({"network": record["network"], "accuracy": accuracy,
                          "per_class": per_class, "total": len(test.labels),
                          "seconds": round(seconds, 2)}))
        return
    table = Table(title=f"{record['network']} on ModelNet10 test ({len(test.labels)} clouds)")
    for col in ("class", "correct", "total", "accuracy"):
        table.add_column(col, justify="left" if col == "class" else "right")
    for c, v in per_class.items():
        table.add_row(c, str(v["correct"]), str(v["total"]),
                      f"{v['correct'] / max(v['total'], 1):.1%}")
    table.add_row("all", str(int((predicted == test.labels).sum())), str(len(test.labels)),
                  f"{accuracy:.1%}", style="bold")
    console.print(table)
