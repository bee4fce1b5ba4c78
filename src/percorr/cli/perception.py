"""``percorr train-perception`` and ``percorr perception-report``: the learned perception h."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from percorr.cli._app import DATA, command, fail, parse_names
from percorr.util.files import write_json


def _set_threads(threads: int) -> None:
    import torch

    if threads < 0:
        fail(f"--threads must be >= 0, got {threads}")
    if threads > 0:
        torch.set_num_threads(threads)


@command("train-perception", panel=DATA)
def train_perception_cmd(
    out: Path | None = typer.Option(
        None, help="Weights file to write (default: the package's shipped weights file)."
    ),
    seed: int = typer.Option(0, help="Seed of the data, the initialisation and the data order."),
    n_train: int = typer.Option(16000, min=1, help="Training frames to render."),
    n_val: int = typer.Option(1024, min=1, help="Validation frames to render."),
    epochs: int = typer.Option(12, min=1, help="Training epochs."),
    batch_size: int = typer.Option(32, min=1, help="Mini-batch size."),
    threads: int = typer.Option(
        1, help="CPU threads for torch (0: torch's default; one is robust on a busy machine)."
    ),
) -> None:
    """Train the learned perception h from scratch.

    Renders training images in the weathers TR01-TR20 and trains the detector and the lane
    network; writes the
    weights (with their metadata) and a JSON card of the run beside them.
    """
    from percorr.perception.train import TrainConfig, train_perception
    from percorr.perception.weights import default_weights_path, save_weights
    from percorr.sim.camera import CameraConfig

    _set_threads(threads)
    cfg = TrainConfig(n_train=n_train, n_val=n_val, epochs=epochs, batch_size=batch_size, seed=seed)
    target = out if out is not None else default_weights_path()
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        typer.echo(f"[{time.perf_counter() - t0:7.1f} s] {msg}", err=True)

    result = train_perception(cfg, CameraConfig(), progress=progress)
    save_weights(target, result.net, CameraConfig(), result.meta)
    card = {"meta": result.meta, "history": result.history}
    write_json(target.with_suffix(".json"), card, indent=1, sort_keys=True)
    val = result.history[-1].get("val_total", float("nan"))
    typer.echo(
        f"trained in {result.seconds / 60:.1f} min; validation loss {val:.4f}; "
        f"wrote {target} ({target.stat().st_size / 1024:.0f} KiB)"
    )


@command("perception-report", panel=DATA)
def perception_report_cmd(
    out: Path = typer.Option(Path("results/perception"), help="Output folder."),
    weathers: str = typer.Option(
        "", help="Comma-separated weathers (default: W1-W6 and TR01-TR20)."
    ),
    frames: int = typer.Option(512, min=10, help="Frames per weather."),
    weights: Path | None = typer.Option(None, help="Weights file (default: the shipped weights)."),
    seed: int = typer.Option(0, help="Seed of the evaluation frames."),
    threads: int = typer.Option(
        1, help="CPU threads for torch (0: torch's default; one is robust on a busy machine)."
    ),
) -> None:
    """Accuracy of h per weather (a CSV and figures).

    Writes a CSV and a figure per weather: detection recall by distance band, false-positive rate,
    and the errors in d_F, d_L and theta.
    """
    from percorr.experiment.perception_report import write_report
    from percorr.perception import load_perception
    from percorr.sim.weather import TEST_WEATHERS, TRAIN_WEATHERS

    if threads < 0:
        fail(f"--threads must be >= 0, got {threads}")
    names = parse_names(weathers) or [*TEST_WEATHERS, *TRAIN_WEATHERS]
    h = load_perception(weights, threads=threads if threads > 0 else None)

    def progress(w: str, done: int, n: int) -> None:
        if done >= n:
            typer.echo(f"{w}: {n} frames", err=True)

    rows, files = write_report(h, names, out, n=frames, seed=seed, progress=progress)
    head = ("rec<=50", "FP", "dF MAE", "dL MAE", "th MAE", "lost")
    typer.echo(f"{'weather':8s} " + " ".join(f"{h:>7s}" for h in head))
    for r in rows:
        typer.echo(
            f"{r['weather']!s:8s} {float(r['recall_le50']):7.3f} {float(r['fp_rate']):7.3f} "
            f"{float(r['dF_mae']):7.2f} {float(r['dL_mae']):7.3f} {float(r['theta_mae_deg']):7.2f} "
            f"{float(r['lane_lost']):7.3f}"
        )
    typer.echo(f"wrote {files[0]} and {len(files) - 2} figures to {out}")
