"""``scorpio compare`` and ``scorpio paper``: reports over run directories and the paper."""

from __future__ import annotations

from pathlib import Path

import typer

from scorpio.errors import ConfigError
from scorpio.pipeline.cli._common import FORCE_HELP, on_interrupt


def compare_command(
    run_dirs: list[Path] = typer.Argument(..., metavar="RUN_DIR...",
                                          help="Run directories written by `scorpio simulate`."),
    out: Path = typer.Option(Path("compare"), "--out", "-o",
                             help="Output directory for metrics.md, index.html and figures."),
    recompute: bool = typer.Option(False, "--recompute",
                                   help="Recompute metrics instead of reading metrics.json."),
    all_rows: bool = typer.Option(False, "--all",
                                  help="Also print the per-event metrics in the terminal."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Compare runs side by side: metrics table and the paper's figures (4a, 4b, 6, 8)."""
    from scorpio.pipeline.analysis.compare import compare_runs, print_table

    result = compare_runs(run_dirs, out, recompute=recompute, force=force)
    print_table(result, include_events=all_rows)


def paper_command(
    out: Path = typer.Option(Path("results/paper"), "--out", "-o",
                             help="Report directory (the batch goes to OUT/batch)."),
    workers: int = typer.Option(None, "--workers",
                                help="Local worker processes (default: the core count)."),
    seeds: int = typer.Option(None, "--seeds",
                              help="Use only the first N seeds of the paper batch (default 3)."),
    resume: bool = typer.Option(False, "--resume",
                                help="Keep runs of OUT/batch already complete with the same "
                                     "code and configuration."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Run the paper's five experiments (ANC, PID, LQR, ANC ablations) and write the claims
    table (claims.md, claims.json), metrics.md, ablation.md, the figures and index.html."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    from scorpio.pipeline.analysis.paper import paper_spec, run_paper, summary_lines

    for name, v in (("--workers", workers), ("--seeds", seeds)):
        if v is not None and v < 1:
            raise ConfigError(f"{name}: expected a positive number, got {v}")
    total = len(paper_spec(seeds).runs)
    console = Console(stderr=True)
    with Progress(TextColumn("paper batch"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console) as bar:
        task = bar.add_task("runs", total=total)

        def progress(done: int, n: int, row: dict | None) -> None:
            bar.update(task, completed=done, total=n)

        with on_interrupt(f"interrupted: finished runs are kept in {out / 'batch'}; "
                          f"`scorpio paper --out {out} --resume` finishes it",
                          progress=bar, stderr=False):
            report = run_paper(out, workers=workers, seeds=seeds, resume=resume,
                               progress=progress, force=force)
    df = report.results
    ok = int((df["status"] == "complete").sum()) if len(df) else 0
    held = sum(c["holds"] for c in report.claims)
    for line in summary_lines(report):
        print(line)
    print(f"{ok}/{len(df)} runs complete; {held}/{len(report.claims)} claims reproduced; "
          f"{report.wall_time_s:.0f} s")
    print(f"report: {report.files['index.html'].resolve()} "
          f"(claims table: {report.files['claims.md'].resolve()})")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``scorpio`` app."""
    app.command("compare")(compare_command)
    app.command("paper")(paper_command)
