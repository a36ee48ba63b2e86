"""``scorpio compare`` and ``scorpio paper``: the run comparison and the paper's experiments."""

from __future__ import annotations

from pathlib import Path

import typer

from scorpio.errors import ConfigError
from scorpio.pipeline.cli._common import FORCE_HELP, Json, on_interrupt, print_json


def compare_command(
    run_dirs: list[Path] = typer.Argument(..., metavar="RUN_DIR...",
                                          help="Run directories written by `scorpio simulate`."),
    out: Path = typer.Option(Path("compare"), "--out", "-o",
                             help="Output directory for metrics.md, index.html and figures."),
    recompute: bool = typer.Option(False, "--recompute",
                                   help="Recompute metrics instead of reading metrics.json."),
    all_rows: bool = typer.Option(False, "--all",
                                  help="Also print the per-event (push1_, …) metrics in "
                                       "the terminal."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    json_out: Json = False,
) -> None:
    """Compare runs side by side: each metric once (angles in degrees) with the difference
    against the first run, and the paper's figures the runs' events call for."""
    from scorpio.pipeline.analysis.compare import compare_runs, print_table

    result = compare_runs(run_dirs, out, recompute=recompute, force=force)
    if json_out:
        import json

        # the table's data file as written (SI units), and where everything went
        table = json.loads(result.json.read_text())
        print_json({**table, "out": result.out, "files": {
            "metrics.md": result.markdown, "index.html": result.html,
            "metrics_table.json": result.json, **result.figures}})
        return
    print_table(result, include_events=all_rows)


def paper_command(
    out: Path = typer.Option(Path("results/paper"), "--out", "-o",
                             help="Report directory (the batch goes to OUT/batch)."),
    workers: int = typer.Option(None, "--workers",
                                help="Local worker processes (default: the core count)."),
    seeds: int = typer.Option(None, "--seeds",
                              help="Use only the first N seeds of the paper batch "
                                   "(default: all, 10)."),
    resume: bool = typer.Option(False, "--resume",
                                help="Keep runs of OUT/batch and OUT/conditions already "
                                     "complete with the same code and configuration."),
    conditions: int = typer.Option(None, "--conditions",
                                   help="Conditions of the claim maps (default: `count` of "
                                        "data/conditions.toml, 200; 0: none)."),
    scheduler: str = typer.Option(None, "--scheduler",
                                  help="Address of a Dask scheduler (tcp://host:8786)."),
    dask_local: int = typer.Option(None, "--dask-local",
                                   help="Start a Dask LocalCluster of N workers."),
    plant: Path = typer.Option(None, "--plant",
                               help="Plant parameter file ([plant] table, e.g. scorpio "
                                    "identify's identified.toml): every run on it; the "
                                    "report names it."),
    params: list[str] = typer.Option([], "--params", metavar="NAME=PATH",
                                     help="Parameters of controller NAME (anc, pid, lqr, "
                                          "lqi) from a parameter file or a `scorpio tune` "
                                          "study directory (its selected.toml; its "
                                          "convergence decides the claims); repeatable. "
                                          "Default: the shipped files."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    lockstep: bool = typer.Option(True, "--lockstep/--no-lockstep",
                                  help="Step the runs that share a timeline together "
                                       "(default; the same results); --no-lockstep: one "
                                       "at a time."),
    json_out: Json = False,
) -> None:
    """Run the paper's five experiments (ANC, PID, LQR, ANC ablations) and the claims over
    the conditions the paper leaves open; write the claims table (claims.md, claims.json),
    conditions.md, metrics.md, ablation.md, the figures, the claim maps and index.html."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    from scorpio.pipeline.analysis.claims import load_claims
    from scorpio.pipeline.analysis.paper import (
        conditions_batch,
        paper_spec,
        run_paper,
        setting_lines,
        summary_lines,
    )

    for name, v in (("--workers", workers), ("--seeds", seeds), ("--dask-local", dask_local)):
        if v is not None and v < 1:
            raise ConfigError(f"{name}: expected a positive number, got {v}")
    if conditions is not None and conditions < 0:
        raise ConfigError(f"--conditions: expected a number >= 0, got {conditions}")
    by_name: dict[str, Path] = {}
    for item in params:
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise ConfigError(f"--params {item!r}: expected NAME=PATH (anc=tuned/anc)")
        if name.strip() in by_name:
            raise ConfigError(f"--params: {name.strip()} given twice")
        by_name[name.strip()] = Path(path.strip())
    # the plant and parameter files are read and checked here, before anything is made
    spec = paper_spec(seeds, plant, by_name)
    total = len(spec.runs)
    if conditions != 0:
        total += len(conditions_batch(load_claims(), conditions, seeds=seeds)[0].runs)
    console = Console(stderr=True)
    with Progress(TextColumn("paper batch"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console) as bar:
        task = bar.add_task("runs", total=total)

        def progress(done: int, n: int, row: dict | None) -> None:
            bar.update(task, completed=done, total=n)

        with on_interrupt(f"interrupted: finished runs are kept in {out / 'batch'}; "
                          f"`scorpio paper --out {out} --resume` finishes it",
                          progress=bar, stderr=json_out):
            report = run_paper(out, workers=workers, seeds=seeds, resume=resume,
                               conditions=conditions, scheduler=scheduler,
                               dask_local=dask_local, fronts=draw_fronts, progress=progress,
                               force=force, lockstep=lockstep, plant=plant,
                               params=by_name or None)
    df = report.results
    ok = int((df["status"] == "complete").sum()) if len(df) else 0
    held = sum(c["holds"] for c in report.claims)
    undecided = sum(not c.get("decided", True) for c in report.claims)
    cdf = report.conditions
    c_ok = int((cdf["status"] == "complete").sum()) if cdf is not None and len(cdf) else 0
    if json_out:
        print_json({"out": out, "runs": len(df), "runs_complete": ok,
                    "condition_runs": None if cdf is None else len(cdf),
                    "condition_runs_complete": None if cdf is None else c_ok,
                    "claims_held": held, "claims_undecided": undecided,
                    "claims": report.claims,
                    "plant": spec.data.get("plant_record"),
                    "params": spec.data.get("params"),
                    "wall_time_s": report.wall_time_s, "files": report.files})
        return
    for line in summary_lines(report):
        print(line)
    for line in setting_lines(spec.data):
        print(line)
    cond = ""
    if cdf is not None:
        cond = f" (+ {c_ok}/{len(cdf)} condition runs)"
    print(f"{ok}/{len(df)} runs complete{cond}; {held}/{len(report.claims)} claims "
          f"reproduced at the paper's point, {undecided} undecided (tuning not "
          f"converged); {report.wall_time_s:.0f} s")
    print(f"report: {report.files['index.html'].resolve()} "
          f"(claims table: {report.files['claims.md'].resolve()})")


def draw_fronts(png: Path) -> Path | None:
    """The tuning fronts figure of ``scorpio paper`` (issue 15: effort against rejection,
    one curve per controller, the shipped points marked), drawn by the tuning package
    from the committed studies ``data/tuning/*/front.parquet``; None (no figure) when
    there are no studies or the tuning package does not draw fronts. The analysis
    package may not import the tuning package, so the report gets it through here."""
    from scorpio.data import data_path

    paths = sorted(data_path("tuning").glob("*/front.parquet"))
    if not paths:
        return None
    try:
        from scorpio.pipeline.tuning.fronts import plot_fronts
    except ImportError:
        return None
    plot_fronts(paths, png)
    return png if png.is_file() else None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``scorpio`` app."""
    app.command("compare")(compare_command)
    app.command("paper")(paper_command)
