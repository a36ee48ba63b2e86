"""``scorpio compare`` (and, later, ``scorpio paper``): reports over run directories."""

from __future__ import annotations

from pathlib import Path

import typer


def compare_command(
    run_dirs: list[Path] = typer.Argument(..., metavar="RUN_DIR...",
                                          help="Run directories written by `scorpio simulate`."),
    out: Path = typer.Option(Path("compare"), "--out", "-o",
                             help="Output directory for metrics.md, index.html and figures."),
    recompute: bool = typer.Option(False, "--recompute",
                                   help="Recompute metrics instead of reading metrics.json."),
    all_rows: bool = typer.Option(False, "--all",
                                  help="Also print the per-event metrics in the terminal."),
) -> None:
    """Compare runs side by side: metrics table and the paper's figures (4a, 4b, 6, 8)."""
    from scorpio.pipeline.report import compare, print_table

    result = compare(run_dirs, out, recompute=recompute)
    print_table(result, include_events=all_rows)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``scorpio`` app."""
    app.command("compare")(compare_command)
