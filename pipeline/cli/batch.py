"""``scorpio batch SPEC`` and ``scorpio batch status DIR``."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from scorpio.errors import EXIT_RUN_FAILED, ConfigError
from scorpio.pipeline.cli import options as opts
from scorpio.pipeline.cli._common import FORCE_HELP, Json, print_json
from scorpio.pipeline.output import safe_name


def register(app: typer.Typer) -> None:
    """Add the ``batch`` command group."""

    @app.command("batch", no_args_is_help=True)
    def run(
        spec: str = typer.Argument(..., help="shipped batch name or a .toml file; or "
                                   "'status' followed by a batch directory"),
        status_dir: Path = typer.Argument(None, help="with 'status': the batch directory"),
        out: Path = typer.Option(None, "--out", help="batch directory (default batches/SPEC)"),
        force: bool = typer.Option(False, "--force", help=FORCE_HELP),
        workers: opts.Workers = None,
        scheduler: opts.Scheduler = None,
        dask_local: opts.DaskLocal = None,
        resume: bool = typer.Option(False, "--resume", help="skip runs already complete"),
        logs: str = typer.Option(None, "--logs", help="all, mcap or none (default: the spec's)"),
        yes: bool = typer.Option(False, "--yes", help="run a spec above the ceiling of "
                                 "100,000 runs (docs/batch.md)"),
        lockstep: opts.Lockstep = True,
        json_out: Json = False,
    ) -> None:
        """Run a batch (scenarios x controllers x seeds x grid x random draws), or
        `scorpio batch status DIR` to print a batch directory's progress and failures."""
        from rich.progress import TextColumn

        from scorpio.pipeline.batch import spec as batch_spec
        from scorpio.pipeline.batch.engine import run_batch

        if spec == "status":
            if status_dir is None:
                raise ConfigError("batch status: expected a batch directory")
            _print_status(status_dir, json_out)
            return
        if status_dir is not None:
            raise ConfigError(f"batch: unexpected argument {str(status_dir)!r}")
        if logs not in (None, "all", "mcap", "none"):
            raise ConfigError(f"--logs: expected all, mcap or none, got {logs!r}")
        opts.check_positive(workers=workers, dask_local=dask_local)
        if scheduler is not None:  # a wrong address: before the spec is expanded
            from scorpio.pipeline.batch.engine import check_scheduler, probe_scheduler

            probe_scheduler(check_scheduler(scheduler))
        s = batch_spec.load(spec, allow_large=yes)
        out = out or Path("batches") / safe_name(s.name)
        failed = [0]
        bar = opts.progress_bar(f"batch {s.name}", TextColumn("failed {task.fields[failed]}"))
        task = bar.add_task("runs", total=len(s.runs), failed=0)

        def progress(done: int, total: int, row: dict | None) -> None:
            # the display (and its refresh thread) starts once the workers are up: a
            # Dask LocalCluster forks its workers from this process (pipeline/batch/engine.py)
            if not bar.live.is_started:
                bar.start()
            if row is not None and row.get("status") != "complete":
                failed[0] += 1
            bar.update(task, completed=done, failed=failed[0])

        df = opts.run_with_bar(
            bar, lambda: run_batch(s, out, workers=workers, scheduler=scheduler,
                                   dask_local=dask_local, resume=resume, logs=logs,
                                   progress=progress, force=force, lockstep=lockstep),
            f"interrupted: finished runs are kept in {out}; "
            f"`scorpio batch {spec} --out {out} --resume` finishes the batch", stderr=json_out)
        ok = int((df["status"] == "complete").sum()) if len(df) else 0
        if json_out:
            bad = df[df["status"] != "complete"] if len(df) else df
            print_json({"name": s.name, "out": out, "runs": len(df), "complete": ok,
                        "failed": len(df) - ok, "results": out / "results.parquet",
                        "summary": out / "summary.md",
                        "failures": [{"label": r["label"], "status": r["status"],
                                      "error": r.get("error")}
                                     for r in bad.to_dict("records")]})
        else:
            print(f"{ok}/{len(df)} runs complete, {len(df) - ok} failed; "
                  f"results: {out / 'results.parquet'}, summary: {out / 'summary.md'}")
        if ok < len(df):  # every output is written; the status tells a script
            print(f"error: {len(df) - ok} of {len(df)} runs failed; `scorpio batch status "
                  f"{out}` lists them, `--resume` retries them", file=sys.stderr)
            raise typer.Exit(EXIT_RUN_FAILED)


def _print_status(out: Path, json_out: bool = False) -> None:
    """Print a batch directory's progress and failures (as JSON with ``json_out``)."""
    from scorpio.pipeline.batch.engine import status

    st = status(out)
    if json_out:
        print_json({**st, "failures": [{"label": label, "error": err}
                                       for label, err in st["failures"]]})
        return
    c = st["counts"]
    print(f"batch {st['name']}: {st['total']} runs: " + ", ".join(
        f"{k} {v}" for k, v in c.items()))
    for label, err in st["failures"]:
        print(f"  failed  {label}: {err}")
