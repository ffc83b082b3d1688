"""``foldcell eval hanging`` and ``foldcell train svm``: the hanging-garment classifier on a
simulated hanging data set (thesis §6.7-6.8, Tables 6.1-6.4).

    foldcell eval hanging --dataset DIR [--weights knnnet.pt] [--icp] [--json]
    foldcell train svm --dataset DIR --out garment_svm.json [--weights knnnet.pt] [--icp]
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from app.perception_cli import _fail, eval_cli
from app.training_cli import train_cli

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

DatasetOpt = Annotated[Path, typer.Option(help="Folder of 'foldcell sim dataset --scenario "
                                          "hanging --items N'.")]
WeightsOpt = Annotated[Path | None, typer.Option(
    help="KnnNet weights (default: the shipped ones, pretrained on ModelNet10).")]
IcpOpt = Annotated[bool, typer.Option(
    "--icp", help="Refine the wrist's poses by ICP before fusing (off by default: see the "
                  "README for what it changed).")]
CategoriesOpt = Annotated[str | None, typer.Option(
    help="Only these categories, comma-separated (e.g. shorts,pants,tshirt,shirt: the "
         "thesis's lowest-point set, Table 6.3, holds no towels).")]


def _features(dataset: Path, weights: Path | None, icp: bool = False,
              categories: str | None = None) -> tuple[Any, Any, list[str], float]:
    from app.hanging_eval import hanging_samples, of_categories, sample_features
    from domain.errors import InvalidInput
    from domain.perception.knn_net import KnnNet
    from domain.perception.network_weights import load_weights, shipped_knnnet

    samples = hanging_samples(dataset)
    if categories is not None:
        samples = of_categories(samples, [c.strip() for c in categories.split(",")])
    net = shipped_knnnet()[0] if weights is None else load_weights(weights)[0]
    if not isinstance(net, KnnNet):
        raise InvalidInput(f"{weights} holds a {type(net).__name__}, not a KnnNet")
    start = time.perf_counter()
    with Progress(console=err_console, transient=True) as bar:
        task = bar.add_task("fusing", total=len(samples))
        features, failed = sample_features(
            samples, net, progress=lambda done, _n: bar.update(task, completed=done),
            refine=icp)
    return samples, features, failed, (time.perf_counter() - start) / len(samples)


@eval_cli.command("hanging")
def eval_hanging_cmd(dataset: DatasetOpt, weights: WeightsOpt = None, icp: IcpOpt = False,
                     categories: CategoriesOpt = None,
                     as_json: Annotated[bool, typer.Option("--json")] = False) -> None:
    """Leave-one-item-out accuracy per category and the confusion matrices for random
    grasps, the lowest point, and both mixed (thesis Tables 6.1-6.4)."""
    from app.hanging_eval import evaluate_hanging

    try:
        samples, features, failed, per_sequence_s = _features(dataset, weights, icp,
                                                               categories)
        with Progress(console=err_console, transient=True) as bar:
            tasks: dict[str, Any] = {}

            def step(setting: str, done: int, total: int) -> None:
                if setting not in tasks:
                    tasks[setting] = bar.add_task(f"leaving items out: {setting}", total=total)
                bar.update(tasks[setting], completed=done)

            result = evaluate_hanging(samples, features, step)
    except Exception as exc:
        raise _fail(exc) from None
    result = {**result, "sequences": len(samples), "not_fused": failed,
              "fuse_and_feature_s_per_sequence": round(per_sequence_s, 3)}
    if as_json:
        print(json.dumps(result))
        return
    for setting, table_no in (("random", "6.1-6.2"), ("lowest", "6.3"), ("mixed", "6.4")):
        got = result[setting]
        if got is None:
            console.print(f"{setting}: no sequences", highlight=False)
            continue
        classes = got["classes"]
        table = Table(title=f"Table {table_no} analogue: {setting} grasps, {got['total']} "
                            f"sequences of {got['items']} items, accuracy "
                            f"{got['accuracy']:.1%} (C {got['C']})")
        table.add_column("truth \\ predicted")
        for c in classes:
            table.add_column(c, justify="right")
        table.add_column("accuracy", justify="right")
        for c, row in zip(classes, got["confusion"], strict=True):
            acc = got["per_category"][c]["accuracy"]
            table.add_row(c, *map(str, row), "-" if acc is None else f"{acc:.1%}")
        console.print(table)
    if failed:
        console.print(f"not fused (nothing seen in the box): {', '.join(failed)}",
                      highlight=False)
    console.print(f"{per_sequence_s:.2f} s per sequence to fuse and pool", highlight=False)


@train_cli.command("svm")
def train_svm_cmd(dataset: DatasetOpt,
                  out: Annotated[Path, typer.Option(help="SVM file (JSON) to write.")],
                  weights: WeightsOpt = None, icp: IcpOpt = False) -> None:
    """Train the garment SVM on all of a hanging data set (C by leave-one-item-out, §6.7)."""
    from app.hanging_eval import save_svm, train_svm
    from app.perception_files import dataset_manifest

    try:
        samples, features, failed, _ = _features(dataset, weights, icp)
        svm, scores = train_svm(samples, features)
        manifest = dataset_manifest(dataset)
    except Exception as exc:
        raise _fail(exc) from None
    not_fused = set(failed)
    made = [s for s in samples if s.name not in not_fused]
    provenance = {"command": "foldcell " + shlex.join(sys.argv[1:]),
                  "dataset": str(dataset),
                  "dataset_made_by": manifest.get("made_by")
                  if isinstance(manifest, dict) else None,
                  "sequences": len(made),
                  "sequences_by_grasp": {g: sum(s.grasp == g for s in made)
                                         for g in sorted({s.grasp for s in made})},
                  "items": len({s.item for s in made}),
                  "weights": "shipped" if weights is None else str(weights), "icp": icp}
    save_svm(svm, scores, out, provenance)
    console.print(f"C = {svm.c} (leave-one-item-out accuracy {scores[svm.c]:.1%}) · {out}",
                  highlight=False)
