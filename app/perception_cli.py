"""``foldcell background|models|perceive|eval``: the spread-garment perception from the shell.

``perceive spread`` is a contract other tools rely on: with ``--json`` stdout holds one
object; exit 2 means an unreadable image or background file, 3 no garment found.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

EXIT_UNREADABLE = 2
EXIT_NO_GARMENT = 3
EXIT_INVALID = 1

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

background_cli = typer.Typer(help="The table's background colour model (thesis §3.1).",
                             no_args_is_help=True)
models_cli = typer.Typer(help="The polygonal garment models (thesis §3.3).",
                         no_args_is_help=True)
perceive_cli = typer.Typer(help="Run the perception on an image.", no_args_is_help=True)
eval_cli = typer.Typer(help="Evaluate the perception on a labelled dataset.",
                       no_args_is_help=True)

MethodOpt = Annotated[str, typer.Option(help="global (Alg. 2) or local (Alg. 1).")]
ModelsOpt = Annotated[Path | None, typer.Option(help="Models file; default: shipped.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")]


def _fail(exc: Exception) -> typer.Exit:
    """Print a domain error and choose the exit code of the contract."""
    from domain.errors import FoldcellError, PerceptionFailed, UnreadableFile

    if isinstance(exc, FoldcellError):
        err_console.print(Text.assemble((exc.code, "bold red"), " ", exc.message))
        if isinstance(exc, UnreadableFile):
            return typer.Exit(EXIT_UNREADABLE)
        if isinstance(exc, PerceptionFailed):
            return typer.Exit(EXIT_NO_GARMENT)
        return typer.Exit(EXIT_INVALID)
    raise exc


@background_cli.command("learn")
def background_learn(
    images: Annotated[list[Path], typer.Argument(help="Images of the empty table, or "
                                                 "images with --mask.")],
    out: Annotated[Path, typer.Option(help="Model file to write (JSON).")],
    mask: Annotated[list[Path] | None, typer.Option(
        help="Background pixels (non-zero): one mask for all images or one per image.")]
    = None,
    components: Annotated[int, typer.Option(help="K, the GMM's components (3 for wood).")]
    = 3,
) -> None:
    """Learn the background GMM and trimap thresholds from table pixels (thesis §3.1)."""
    from app.perception_files import background_provenance, learn_background, save_json

    try:
        model = learn_background(images, mask or [], components)
    except Exception as exc:
        raise _fail(exc) from None
    data = model.to_dict()
    data["provenance"] = background_provenance(images, mask or [], components)
    save_json(data, out)
    console.print(f"background model of {components} components in {out}", highlight=False)


@models_cli.command("learn")
def models_learn(
    dataset: Annotated[Path, typer.Option(help="Folder of annotated samples "
                                          "(foldcell sim dataset --scenario spread).")],
    out: Annotated[Path, typer.Option(help="Models file to write (JSON).")],
    per_category: Annotated[int, typer.Option(help="Samples per category (thesis: 20).")]
    = 20,
) -> None:
    """Learn the five polygonal models: a normal per inner angle and relative edge length."""
    from app.perception_files import learn_models, write_models

    try:
        models, provenance = learn_models(dataset, per_category)
    except Exception as exc:
        raise _fail(exc) from None
    write_models(models, provenance, out)
    table = Table("category", "vertices", "samples")
    for cat, model in models.items():
        table.add_row(cat, str(model.size), str(len(provenance["samples"][cat])))
    console.print(table)
    console.print(f"models in {out}", highlight=False)


@perceive_cli.command("spread")
def perceive_spread_cmd(
    image: Annotated[Path, typer.Argument(help="Top-view RGB image of a spread garment.")],
    background: Annotated[Path | None, typer.Option(
        help="Background model file (JSON), or an image of the empty table. Default: the "
             "model of the simulated table.")] = None,
    category: Annotated[str | None, typer.Option(
        help="towel, shorts, pants, tshirt or shirt; default: fit all, keep the best.")]
    = None,
    method: MethodOpt = "global",
    models: ModelsOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Find the garment's landmarks: segment, simplify the contour, match the model (ch. 3)."""
    from app.perception_files import load_background, load_models, read_rgb
    from domain.errors import InvalidInput
    from domain.perception.spread_pose import perceive_spread

    try:
        if method not in ("global", "local"):
            raise InvalidInput(f"no matching method {method!r}: global or local")
        rgb = read_rgb(image)
        bg = load_background(background)
        pose = perceive_spread(rgb, bg, load_models(models), category=category,
                               method=method)  # type: ignore[arg-type]
    except Exception as exc:
        raise _fail(exc) from None
    fit = pose.fit
    result: dict[str, Any] = {
        "category": fit.category, "method": fit.method, "cost": round(fit.cost, 4),
        "landmarks": [{"name": n, "x": round(x, 2), "y": round(y, 2)}
                      for n, (x, y) in fit.landmarks.items()],
        "polygon": [[round(float(x), 2), round(float(y), 2)] for x, y in fit.simplified],
        "timings_ms": {k: round(v, 2) for k, v in pose.timings_ms.items()},
    }
    if as_json:
        print(json.dumps(result))
        return
    table = Table("landmark", "x (px)", "y (px)", title=f"{fit.category} ({fit.method} "
                  f"matching, cost {fit.cost:.2f})")
    for lm in result["landmarks"]:
        table.add_row(lm["name"], f"{lm['x']:.1f}", f"{lm['y']:.1f}")
    console.print(table)
    console.print(" ".join(f"{k} {v:.1f} ms" for k, v in pose.timings_ms.items()),
                  highlight=False)


@perceive_cli.command("hanging")
def perceive_hanging_cmd(
    views: Annotated[Path, typer.Option(
        help="Folder of depth PNGs (uint16 mm) and their poses.json (camera_to_world and "
             "tool_to_world per view).")],
    svm: Annotated[Path | None, typer.Option(
        help="Garment SVM file (JSON); default: the shipped one.")] = None,
    weights: Annotated[Path | None, typer.Option(
        help="KnnNet weights; default: the shipped ones (ModelNet10).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the point sampling.")] = 0,
    icp: Annotated[bool, typer.Option(
        "--icp", help="Refine the wrist's poses by ICP before fusing.")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Name a hanging garment's category from depth views turned by the wrist (ch. 6): fuse
    them (TSDF), draw clouds of 1024 points, the mean of their KnnNet pooled features, the
    linear SVM."""
    import time

    import numpy as np

    from app.hanging_files import load_hanging_classifier, read_hanging_views
    from domain.perception.hanging import fuse_hanging

    try:
        classifier = load_hanging_classifier(svm, weights)
        seen = fuse_hanging(read_hanging_views(views), np.random.default_rng(seed),
                            refine=icp)
        start = time.perf_counter()
        category, probabilities = classifier.classify(seen.clouds)
        timings = {**seen.timings_ms, "classify": (time.perf_counter() - start) * 1e3}
    except Exception as exc:
        raise _fail(exc) from None
    result = {"category": category,
              "probabilities": {c: round(p, 4) for c, p in probabilities.items()},
              "surface_points": len(seen.surface),
              "timings_ms": {k: round(v, 2) for k, v in timings.items()}}
    if as_json:
        print(json.dumps(result))
        return
    table = Table("category", "probability", title=f"a hanging {category}")
    for name, p in sorted(probabilities.items(), key=lambda kv: -kv[1]):
        table.add_row(name, f"{p:.3f}")
    console.print(table)
    console.print(" ".join(f"{k} {v:.1f} ms" for k, v in timings.items()), highlight=False)


@perceive_cli.command("folded")
def perceive_folded_cmd(
    rgb: Annotated[Path, typer.Option(help="Top-view RGB image of a folded garment.")],
    depth: Annotated[Path, typer.Option(help="Its registered depth PNG: uint16 millimetres, "
                                        "0 = missing.")],
    background: Annotated[Path | None, typer.Option(
        help="Background model file (JSON), or an image of the empty table. Default: the "
             "model of the simulated table.")] = None,
    fx: Annotated[float, typer.Option(help="The camera's focal length in pixels: sizes the "
                                      "2 cm disc of §5.2.")] = 570.3,
    as_json: JsonOpt = False,
) -> None:
    """Find a folded garment's top layers and the folding axis of the one to unfold first:
    segment, heights above the fitted table, EM, graph cut, axis (ch. 5). No fold found:
    empty top_layers, exit 0."""
    from app.folded_eval import read_depth, result_json
    from app.perception_files import load_background, read_rgb
    from domain.perception.folded_layers import perceive_folded

    try:
        image = read_rgb(rgb)
        found = perceive_folded(image, read_depth(depth), load_background(background), fx=fx)
    except Exception as exc:
        raise _fail(exc) from None
    result = result_json(found)
    if as_json:
        print(json.dumps(result))
        return
    if not found.top_layers:
        console.print("no fold found: the garment lies in one layer", highlight=False)
    for k, layer in enumerate(result["top_layers"]):
        mark = " (unfold first)" if k == found.chosen else ""
        console.print(f"top layer {k}{mark}: {layer['area_px']} px, "
                      f"{len(layer['polygon'])}-point outline", highlight=False)
    if found.top_layers:
        console.print(f"axis: {result['axis']}", highlight=False)
    console.print(f"heights: bottom {result['mu_b_mm']} mm, top {result['mu_t_mm']} mm, "
                  f"sigma {result['sigma_mm']} mm", highlight=False)
    console.print(" ".join(f"{k} {v:.1f} ms" for k, v in found.timings_ms.items()),
                  highlight=False)


@eval_cli.command("spread")
def eval_spread_cmd(
    dataset: Annotated[Path, typer.Option(help="Folder of annotated spread samples.")],
    method: Annotated[str, typer.Option(help="local, global or both.")] = "both",
    background: Annotated[Path | None, typer.Option(
        help="Background model file or empty-table image; default: the simulated table's.")]
    = None,
    models: ModelsOpt = None,
    histogram: Annotated[Path | None, typer.Option(
        help="Where to write the displacement histogram PNG (Fig. 3.11); default: "
             "spread_displacements.png here.")] = None,
    limit: Annotated[int | None, typer.Option(help="Only the first N samples.")] = None,
    grabcut_scale: Annotated[int, typer.Option(
        help="GrabCut's resolution divisor (1: full resolution, the thesis's).")] = 2,
    as_json: JsonOpt = False,
) -> None:
    """The analogue of thesis Table 3.1 and Fig. 3.11 on a labelled dataset."""
    from app.perception_files import load_background, load_models
    from app.spread_eval import evaluate, histogram_png, report_table

    methods = ["local", "global"] if method == "both" else [method]
    try:
        if any(m not in ("local", "global") for m in methods):
            from domain.errors import InvalidInput

            raise InvalidInput(f"no method {method!r}: local, global or both")
        report = evaluate(dataset, load_background(background), load_models(models),
                          methods, limit=limit,  # type: ignore[arg-type]
                          grabcut_scale=grabcut_scale)
    except Exception as exc:
        raise _fail(exc) from None
    out = histogram or Path("spread_displacements.png")
    try:
        histogram_png(report, out)
    except OSError as exc:
        err_console.print(f"cannot write {out}: {exc}")
    else:
        report["histogram"] = str(out)
    if as_json:
        print(json.dumps(report))
        return
    for table in report_table(report):
        console.print(table)
    console.print(f"histogram: {out}", highlight=False)


@eval_cli.command("folded")
def eval_folded_cmd(
    dataset: Annotated[Path, typer.Option(help="Folder of folded samples (foldcell sim "
                                          "dataset --scenario folded).")],
    background: Annotated[Path | None, typer.Option(
        help="Background model file or empty-table image; default: the simulated table's.")]
    = None,
    limit: Annotated[int | None, typer.Option(help="Only the first N samples.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """The analogue of thesis Table 5.1: layers and folding axis found, failures by cause,
    the layer boundary's displacement."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from app.folded_eval import evaluate_folded, report_json, table
    from app.perception_files import load_background

    try:
        bg = load_background(background)
        with Progress(TextColumn("folded samples"), BarColumn(), MofNCompleteColumn(),
                      console=err_console, transient=True) as bar:
            task = bar.add_task("", total=None)
            scores = evaluate_folded(dataset, bg, limit=limit,
                                     progress=lambda i, n: bar.update(task, completed=i,
                                                                      total=n))
    except Exception as exc:
        raise _fail(exc) from None
    if as_json:
        print(json.dumps(report_json(scores)))
        return
    console.print(table(scores))


@eval_cli.command("ctu")
def eval_ctu_cmd(
    data: Annotated[Path, typer.Option(help="The CTU sample folder (cloA*.yaml, cloC*.png).")]
    = Path("../shared/data/ctu_spread_garments"),
    models: ModelsOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """The pixel error per landmark on the real CTU spread garments (flat and wrinkled)."""
    from app.ctu_eval import evaluate_ctu
    from app.perception_files import load_models

    try:
        rows = evaluate_ctu(data, load_models(models))
    except Exception as exc:
        raise _fail(exc) from None
    if as_json:
        print(json.dumps({"data": str(data), "images": rows}))
        return
    for row in rows:
        table = Table("landmark", "error (px)", title=f"{row['image']}: {row['shape']} "
                      f"{row['type']}, {row['model']} model, {row['size'][0]}x{row['size'][1]}")
        for name, err in row["errors_px"].items():
            table.add_row(name, f"{err:.1f}")
        table.add_row("largest", f"{row['max_px']:.1f}")
        console.print(table)
